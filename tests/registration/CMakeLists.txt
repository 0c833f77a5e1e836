# KD-tree, voxel grid, GICP and voxelized GICP. The real-data test reads $VLMA_REAL_DATA/gicp_pair and skips
# when the variable is unset.
vlma_add_test(NAME registration_test
  SOURCES kdtree_test.cpp voxel_test.cpp gicp_test.cpp gaussian_voxels_test.cpp depth_guess_test.cpp
  LIBS vlma_align vlma_io vlma_core)
