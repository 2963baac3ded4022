# TUM RGB-D Freiburg 2 (Kinect "fr2") colour camera, 640x480, as published with the benchmark and used by
# ORB-SLAM2's TUM2.yaml: `--calib tum-fr2`. Distorted colour images (OpenCV k1 k2 p1 p2 k3); depth registered
# to colour, 5000 units per metre.
fx: 520.9
fy: 521.0
cx: 325.1
cy: 249.7
width: 640
height: 480
distortion: [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]
fps: 30.0
bf: 40.0  # virtual baseline x fx of --depth sensor (ORB-SLAM2's TUM value)
depth_map_factor: 5000.0
