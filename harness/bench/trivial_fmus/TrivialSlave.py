"""The wrapper's floor: a pythonfmu slave with the CollisionObserver's interface that computes nothing.

``cobot-observer bench`` builds it at bench time (``resources/n_joints.txt`` gives n)
and times one full communication step through fmpy exactly as for the observer:
set the 3n Real inputs q, qd, tau; doStep; get the 2n Real outputs r, tau_f; get
the 2n + 3 Boolean outputs collision[i], collision, contact[i], contact, fault.

Every variable uses pythonfmu's DEFAULT getter/setter (an attribute per variable,
one Python call per variable per get/set), i.e. the cost of the wrapper as
pythonfmu ships it. ``do_step`` does no work at all.
"""
from pathlib import Path

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TrivialSlave(Fmi2Slave):
    author = "cobot-observer bench"
    description = "no-op slave with the CollisionObserver's inputs and outputs (wrapper floor)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n_file = Path(self.resources) / "n_joints.txt" if self.resources else None
        n = int(n_file.read_text()) if n_file is not None and n_file.is_file() else 7
        inp, out = Fmi2Causality.input, Fmi2Causality.output
        cont, disc = Fmi2Variability.continuous, Fmi2Variability.discrete
        for base in ("q", "qd", "tau"):
            for i in range(n):
                self._add(Real, f"{base}[{i + 1}]", 0.0, inp, cont)
        for base in ("r", "tau_f"):
            for i in range(n):
                self._add(Real, f"{base}[{i + 1}]", 0.0, out, cont)
        for base in ("collision", "contact"):
            for i in range(n):
                self._add(Boolean, f"{base}[{i + 1}]", False, out, disc)
            self._add(Boolean, base, False, out, disc)
        self._add(Boolean, "fault", False, out, disc)

    def _add(self, cls, name, value, causality, variability):
        setattr(self, name, value)   # pythonfmu's default getter/setter read this attribute
        self.register_variable(cls(name, causality=causality, variability=variability), nested=False)

    def do_step(self, current_time, step_size):
        return True
