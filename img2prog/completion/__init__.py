"""Program completion of photo reconstructions: photo -> raw voxels -> program-completed voxels."""
