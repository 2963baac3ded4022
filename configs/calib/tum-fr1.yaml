# TUM RGB-D Freiburg 1 (Kinect "fr1") colour camera, 640x480, as published with the benchmark (the ROS default
# intrinsics replaced by its own calibration) and used by ORB-SLAM2's TUM1.yaml: `--calib tum-fr1`.
# The colour images of the fr1 sequences are distorted (OpenCV k1 k2 p1 p2 k3 below); their depth maps are
# registered to the colour camera, 5000 units per metre.
fx: 517.3
fy: 516.5
cx: 318.6
cy: 255.3
width: 640
height: 480
distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
fps: 30.0
bf: 40.0  # virtual baseline x fx of --depth sensor (ORB-SLAM2's TUM value)
depth_map_factor: 5000.0
