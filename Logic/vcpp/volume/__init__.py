"""Input and grids: reading hematoma segmentations (Slicer ``.seg.nrrd``, labelmaps, NIfTI,
surface meshes), isotropic voxel grids in image space, the safety margin, markups files
and synthetic phantoms. Depends only on numpy, scipy, pynrrd, nibabel, trimesh and vtk."""
