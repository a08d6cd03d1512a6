"""The BarrettHand emulators: the hand's firmware as a sans-IO state machine on
a simulated clock (:mod:`.firmware`, bytes in, bytes out), served on a
pseudo-terminal as the BH8-262 (:mod:`.emulator`) or as the BH8-280's CAN
pucks (:mod:`.can_emulator`), over a plant: kinematic (:mod:`.model`) or the
emulated lab's MuJoCo hand (:mod:`.mujoco_model`)."""
