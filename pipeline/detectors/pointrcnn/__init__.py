"""PointRCNN (Shi, Wang and Li, 2019) for upright tree trunks, in plain PyTorch.

Modules: :mod:`.ops` (vectorized PointNet++ operations), :mod:`.backbone` (PointNet++),
:mod:`.boxes` (trunk box coding and BEV NMS), :mod:`.rpn` (stage 1: foreground segmentation and
bin-based proposals), :mod:`.rcnn` (stage 2: RoI pooling, canonical transform, refinement),
:mod:`.config` (the frozen hyperparameters), :mod:`.model` (the network), :mod:`.family`
(``FAMILY``, what the shared trainer drives).
"""
