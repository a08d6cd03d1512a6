"""Grasp studies (issue 18, item 4): a TOML spec of a grid of episodes
(:mod:`.spec`), run and resumed into the grasp database (:mod:`.runner`),
reported by :mod:`wam_gad.study_report`; ``wam experiment`` (:mod:`.cli`)."""
