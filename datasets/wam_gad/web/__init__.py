"""The grasp database website (issue 16): ``wam db serve``.

Browse, filter and sort every experiment; one experiment's metadata, notes,
labels, server-drawn plots, Rerun replay and downloads (``.rrd``, LeRobot v3,
CSV); success statistics with confidence intervals; experiments compared
side by side; a JSON API with its OpenAPI schema behind the same queries.

Modules: :mod:`.app` (the FastAPI application), :mod:`.series` (signals,
decimated), :mod:`.svg` (charts), :mod:`.export_cli` (downloads, made in a
child process), ``templates/`` and ``static/``.

Layer: part of :mod:`wam_gad`; it imports the rest of the package and the
robot description, never a robot or a simulator.
"""
