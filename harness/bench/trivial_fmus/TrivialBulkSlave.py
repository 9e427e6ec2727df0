"""Informational floor below the target's: TrivialSlave's interface with ONE Python call per bulk get/set.

Same variables as ``TrivialSlave.py`` (3n Real inputs, 2n Real outputs, 2n + 3 Boolean outputs),
but ``get_real``/``set_real``/``get_boolean`` are overridden to index numpy arrays by value
reference, as the CollisionObserver's VariableTable does. What remains is fmpy (ctypes) and the
pythonfmu C wrapper: the least any pythonfmu slave with this interface can cost per step.
"""
from pathlib import Path

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TrivialBulkSlave(Fmi2Slave):
    author = "cobot-observer bench"
    description = ("no-op slave with the CollisionObserver's interface and bulk get/set "
                   "(fmpy + C wrapper floor)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n_file = Path(self.resources) / "n_joints.txt" if self.resources else None
        n = int(n_file.read_text()) if n_file is not None and n_file.is_file() else 7
        inp, out = Fmi2Causality.input, Fmi2Causality.output
        cont, disc = Fmi2Variability.continuous, Fmi2Variability.discrete
        names = [(Real, f"{b}[{i + 1}]", inp, cont) for b in ("q", "qd", "tau") for i in range(n)]
        names += [(Real, f"{b}[{i + 1}]", out, cont) for b in ("r", "tau_f") for i in range(n)]
        for base in ("collision", "contact"):
            names += [(Boolean, f"{base}[{i + 1}]", out, disc) for i in range(n)]
            names.append((Boolean, base, out, disc))
        names.append((Boolean, "fault", out, disc))
        for cls, name, causality, variability in names:
            setattr(self, name, False if cls is Boolean else 0.0)   # for the modelDescription's start values
            self.register_variable(cls(name, causality=causality, variability=variability), nested=False)
        self._reals = np.zeros(len(names))
        self._bools = np.zeros(len(names), dtype=bool)

    def get_real(self, vrs):
        return self._reals[vrs].tolist()

    def set_real(self, vrs, values):
        self._reals[vrs] = values

    def get_boolean(self, vrs):
        return self._bools[vrs].tolist()

    def set_boolean(self, vrs, values):
        self._bools[vrs] = values

    def do_step(self, current_time, step_size):
        return True
