"""OptiTrack tracking: NatNet streaming client, server emulator, and the
conversions from the camera frame to the robot base (thesis §3.1.2, §3.3)."""
