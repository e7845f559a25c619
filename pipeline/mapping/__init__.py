"""Global map building: voxel fusion of posed frames and pose refinement."""
