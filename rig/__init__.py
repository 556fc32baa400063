"""rig: drivers for the physical gantry (GRBL 1.1), the camera (AprilTags) and the BioTac bridge.

A peer of `sim`: neither imports the other, nor hapctl. pyserial and cv2 are imported where used.
"""
