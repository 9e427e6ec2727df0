import os
import sys
from pathlib import Path

# before anything imports numpy: one BLAS thread, as the cobot_observer package sets it (harness/__init__.py)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("MPLBACKEND", "Agg")


def shared(*parts) -> Path:
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared data not available: {p}")
    return p


@pytest.fixture
def ur10e_urdf():
    return shared("ur10e", "ur10e.urdf")


@pytest.fixture
def planar2r(tmp_path):
    from arms import planar_2r_urdf
    return planar_2r_urdf(tmp_path / "planar2r.urdf")
