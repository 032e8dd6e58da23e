"""recon: calibration, segmentation, orientation, point cloud and cover strands (images -> oriented cloud)."""
