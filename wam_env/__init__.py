"""The simulated WAM + BarrettHand test bed: kinematics, simulation under the
compiled controller, the Gymnasium environments (``WAMReach-v0``,
``WAMGrasp-v0``, ``WAMGraspReal-v0``, registered on import), and the
procedures (calibration, identification).

Layer (issue 13): above the drivers (:mod:`wam_bridge`) and the emulators
(:mod:`wam_lab`). Of :mod:`wam_gad` it imports the record types only
(:mod:`wam_gad.records`: every step's ``info["controller_ticks"]`` and
``info["tracking"]`` are the batches the database stores); only the ``wam``
commands, :mod:`wam_env.cli`, :mod:`wam_env.commands` and
:mod:`wam_env.resim`, join the two further. The environments need the ``[sim]`` extra; without it (a lab PC's base
install) nothing is registered and the calibration still runs."""

from wam_description.gl import prefer_offscreen_gl as _prefer_offscreen_gl

_prefer_offscreen_gl()        # before MuJoCo's first import: EGL without a display

import importlib.util as _util  # noqa: E402

if _util.find_spec("gymnasium") is not None:   # the [sim] extra
    from .registration import register_envs as _register_envs

    _register_envs()
