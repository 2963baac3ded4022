# TUM RGB-D Freiburg 3 (Asus Xtion "fr3") colour camera, 640x480, as published with the benchmark and used by
# ORB-SLAM2's TUM3.yaml: `--calib tum-fr3`. The fr3 images are already undistorted (no distortion); depth
# registered to colour, 5000 units per metre.
fx: 535.4
fy: 539.2
cx: 320.1
cy: 247.6
width: 640
height: 480
fps: 30.0
bf: 40.0  # virtual baseline x fx of --depth sensor (ORB-SLAM2's TUM value)
depth_map_factor: 5000.0
