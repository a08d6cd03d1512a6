"""Real-robot bridge: the thesis UDP protocol, Barrett CAN pucks, BarrettHand serial, OptiTrack NatNet, calibration."""
