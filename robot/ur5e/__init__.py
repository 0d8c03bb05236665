"""The real cell: UR5e (ur_rtde), Robotiq 2F-140 (URCap socket), Zivid 2+ M130, OpenCV side
camera. Vendor SDKs are imported lazily, here only."""
