"""The real-robot bridge: drivers and wire protocols only.

* the thesis's UDP protocol to the controller (:mod:`.udp_protocol`, the
  packet tables in ``WIRE.md``; :mod:`.client`, :mod:`.auth`) and the
  real-time process itself (:mod:`.wamd`, which starts the compiled ``wamd``);
* the Barrett CAN puck protocol, host side (:mod:`.can_protocol`,
  :mod:`.property_table`, :mod:`.puck_host`) over CAN transports
  (:mod:`.can_transport`, :mod:`.cannelloni`);
* the BarrettHand drivers, serial and CAN (:mod:`.hand`);
* the OptiTrack NatNet client and the camera-to-base frames (:mod:`.tracking`).

Layer (issue 13): it imports the robot description and :mod:`wamctl` only,
never MuJoCo, :mod:`wam_env` or :mod:`wam_gad`; its dependencies are the base
install's (numpy, scipy for the marker fits, python-can, pyserial, tqdm), so a
lab PC that runs the drivers installs nothing else. The emulators these drivers are tested against are :mod:`wam_lab`.
"""
