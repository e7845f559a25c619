"""File formats of recordings and of what the project writes (one module per format).

Foreign formats read into (or written from) the pipeline's records:

ROS bags (:mod:`~pipeline.io.formats.rosbag`, decoding :mod:`~pipeline.io.formats.pointcloud2`),
stereo pairs (:mod:`~pipeline.io.formats.stereo`), depth images (:mod:`~pipeline.io.formats.depth`),
pose files (:mod:`~pipeline.io.formats.poses`), point files (:mod:`~pipeline.io.formats.pointfiles`),
KITTI labels (:mod:`~pipeline.io.formats.kitti`), map clouds
(:mod:`~pipeline.io.formats.map_cloud`) and reviewed trees
(:mod:`~pipeline.io.formats.reviewed_trees`).
"""
