"""The names of jaxvs's built-in choices, importable without JAX.

Each choice is defined here once: the library module that implements it
takes its names from here, and the command line lists them from here, so
``jaxvs --help`` imports no JAX and the two cannot drift apart
(``tests/test_api.py`` checks each against its implementation).

A controller a user registers ([`jaxvs.control.register_controller`][jaxvs.control.registry.register_controller])
joins `CONTROLLERS` in its process only: the registry, not this tuple, is
what the loop, ``jaxvs.io`` and ``jaxvs.runtime.Servo`` resolve a name with.
"""

__all__ = ["CONTROLLERS", "SLIDING_MODE", "LAWS", "SWITCHES", "SENSING_PRESETS", "ARM_PRESETS", "ESTIMATOR_GRADIENTS", "OBJECTIVES",
           "SCENARIOS", "TARGETS"]

#: The built-in controllers ([`jaxvs.control.make_controller`][jaxvs.control.registry.make_controller]):
#: the paper's sliding-mode law, ViSP's classical PBVS and the sliding-mode
#: law with an adapted switching gain.
CONTROLLERS = ("smc", "pbvs", "adaptive-smc")
#: The built-in controllers with a sliding surface, which take the law and
#: switch settings (``--law``, ``--switch``).
SLIDING_MODE = ("smc", "adaptive-smc")
#: The sliding-mode law's forms (``SMCConfig.law``, ``--law``).
LAWS = ("implicit", "explicit", "explicit-relative", "law2", "paper")
#: The switching functions of the sliding-mode law (``SMCConfig.switch``, ``--switch``).
SWITCHES = ("sign", "sat", "tanh", "rational")
#: The sensing presets (``jaxvs.sim.SENSING``, ``--sensing``).
SENSING_PRESETS = ("paper", "ideal")
#: The simulated arms (``jaxvs.sim.ARMS``, ``--arm``).
ARM_PRESETS = ("paper", "ideal", "runtime")
#: How derivatives pass the estimator (``SimConfig.estimator_gradient``, ``--gradient``).
ESTIMATOR_GRADIENTS = ("exact", "straight-through")
#: The tuner's objectives (``TuneConfig.objective``, ``--objective``).
OBJECTIVES = ("bounded", "mean-square")
#: The command line's target trajectories (``--scenario``): the paper's two
#: experiments and random smooth trajectories.
SCENARIOS = ("exp1", "exp2", "random")
#: The rendered and detected targets (``--target``): four colour discs or an ArUco marker.
TARGETS = ("discs", "aruco")
