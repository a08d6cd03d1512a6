"""The BarrettHand emulators: the hand's firmware as a sans-IO state machine on
a simulated clock (:mod:`.firmware`, bytes in, bytes out), served on a
pseudo-terminal as the BH8-262 (:mod:`.emulator`) or as the BH8-280's CAN
pucks (:mod:`.can_emulator`, on :mod:`wam_lab.puck_firmware` as the arm's
pucks), over a plant: kinematic (:mod:`.model`) or the emulated lab's MuJoCo
hand (:mod:`.mujoco_model`). Both hands move by :mod:`.motion`'s trapezoid
and move-until-stalled."""
