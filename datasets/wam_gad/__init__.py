"""The Grasp Acquisition Database (thesis §3.4): every episode, sim or real, as a queryable, replayable record."""
