"""Writers of synthetic drives: unified MCAP, ground truth, KITTI Raw, RobotCar, ROS1 bag."""
