"""The ground the robot walks on, as a sensor saw it: scans read into the terrain frame, gridded, and
scored for a gripper. A point cloud (.pcd, .ply) is read (:mod:`controller.ground.scan_io`), expressed in
a frame whose z is the scan's best-fit plane normal (:mod:`controller.ground.frame`), cleaned of
outliers and gridded into a height map whose unseen cells are filled no higher than what the sensor saw
around them (:mod:`controller.ground.gridding`); :func:`controller.ground.scanned.load_ground` does all of
it and keeps where every figure came from."""
