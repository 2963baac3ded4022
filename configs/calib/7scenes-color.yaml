# 7-Scenes colour camera (Kinect v1 RGB), for `--calib configs/calib/7scenes-color.yaml` on 7-Scenes folders.
# The dataset's camera-intrinsics.txt (fx = fy = 585) is the DEPTH camera's, and the depth maps are not
# registered to the colour images. This file gives the colour camera fx = fy = 525 (the Kinect RGB value used
# by e.g. DSAC*; an epipolar fit of ORB matches with the dataset poses on redkitchen gave 525-530 px, median
# error 1.1 px at 530 vs 3.0 px at 585) and the depth camera as depth_*: readers resample each depth map into
# the colour camera (same optical centre, the ~2.5 cm baseline is neglected; borders outside the depth
# camera's narrower view get no depth).
fx: 525.0
fy: 525.0
cx: 320.0
cy: 240.0
width: 640
height: 480
depth_map_factor: 1000.0
depth_fx: 585.0
depth_fy: 585.0
depth_cx: 320.0
depth_cy: 240.0
