"""The native observer FMU under AddressSanitizer and UBSan (issue 23, Build 5).

``native_fmi_driver.c`` is compiled with the FMU's own ``sources/`` under
``-fsanitize=address,undefined -fno-sanitize-recover=all`` (any memory error, leak or undefined
behaviour ends the run with a non-zero exit) and drives the FMI 2.0 API: the lifecycle, state
save/restore/serialise (also forged and corrupted bytes), bad arguments (NULL arrays, wrong value
references, calls after fmi2Terminate) and a seeded random sequence of 20 000 calls, valid or not.
Each check prints counts the assertions below read. gcc's sanitizer runtimes (libasan8, libubsan1 on
Debian 12) come with ``gcc`` through libgcc-12-dev; when they cannot run the test skips, and fails
instead when the environment variable ``CI`` is set (as ``.ci/run`` sets it).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from cobot_observer.build import c_compiler, model_files
from cobot_observer.native.fmu import build_native_fmu

DRIVER = Path(__file__).with_name("native_fmi_driver.c")
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=23", "UBSAN_OPTIONS": "print_stacktrace=1"}


def _unavailable(why: str):
    if os.environ.get("CI"):
        pytest.fail(f"the sanitizer test cannot run under CI: {why}")
    pytest.skip(why)


def _sanitizers_run(cc: str, tmp: Path) -> str:
    """"" if gcc's ASan/UBSan build and run a trivial program here, else why not."""
    src = tmp / "probe.c"
    src.write_text("#include <stdlib.h>\nint main(void){int *p = malloc(4); p[0] = 1; int r = p[0] - 1;"
                   " free(p); return r;}\n")
    exe = tmp / "probe"
    cp = subprocess.run([cc, *SAN, "-o", str(exe), str(src)], capture_output=True, text=True)
    if cp.returncode != 0:
        return f"{cc} cannot build with -fsanitize=address,undefined ({cp.stderr.strip()[:300]})"
    run = subprocess.run([str(exe)], capture_output=True, text=True, env={**os.environ, **ENV}, timeout=60)
    if run.returncode != 0:
        return f"a sanitized program cannot run here (exit {run.returncode}: {run.stderr.strip()[:300]})"
    return ""


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    cc = c_compiler()
    if cc is None:
        _unavailable("no C compiler")
    tmp = tmp_path_factory.mktemp("sanitize")
    why = _sanitizers_run(cc, tmp)
    if why:
        _unavailable(why)
    fmu = build_native_fmu(*model_files("cobot6r"), tmp / "fmu", "cobot6r")
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                z.extract(name, tmp)
    src = tmp / "sources"
    shutil.copy2(DRIVER, src / DRIVER.name)
    exe = tmp / "driver"
    units = [src / DRIVER.name] + [src / u for u in ("observer_kernel.c", "cobs_dynamics.c", "cobs_model.c")]
    cp = subprocess.run([cc, "-std=c99", "-ffp-contract=off", *SAN, "-I", str(src), "-o", str(exe),
                         *map(str, units), "-lm"], capture_output=True, text=True)
    assert cp.returncode == 0, cp.stderr[-3000:]
    return exe


def _run(exe: Path, calls: int, seed: int) -> dict[str, dict[str, float]]:
    cp = subprocess.run([str(exe), str(calls), str(seed)], capture_output=True, text=True,
                        env={**os.environ, **ENV}, timeout=600)
    assert cp.returncode == 0, f"exit {cp.returncode}\n{cp.stdout[-2000:]}\n{cp.stderr[-6000:]}"
    assert "runtime error" not in cp.stderr and "Sanitizer" not in cp.stderr, cp.stderr[-6000:]
    out = {}
    for line in cp.stdout.splitlines():
        name, *pairs = line.split()
        out[name] = {k: float(v) for k, v in (p.split("=", 1) for p in pairs)}
    return out


def test_native_fmu_under_asan_and_ubsan(driver):
    r = _run(driver, 20000, 1)
    # item 1: a state saved before initialisation: every step refused and fail-safe until the FMU is
    # initialised again; then K_r is the one in use and a 200 N·m step is flagged on every sample
    p = r["pre_init_state"]
    assert p["refused"] == p["failsafe"] == 50 and p["reinit"] == 0 and p["K_r1"] == 25.0
    assert p["flagged"] == p["of"] == 700         # samples 400..1099
    # item 2: time 2 ms backwards does not release the latched 5 N·m (threshold 7, contact level 3.5);
    # an acknowledge does
    b = r["backwards_time"]
    assert b["latched_before"] == 500 and b["flagged_after"] == b["of"] == 2000
    assert b["released_after_ack"] == 499         # samples 4001..4499
    # item 3: hold_time = -1 is refused (fmi2Error) and the value in use stays; the 50 N·m contact is
    # flagged; a zero step is fmi2Error with the outputs fail-safe, the next step recovers
    i = r["invalid_tunable"]
    assert i["set_status"] == 3 and i["hold_time"] == 0.5 and i["flagged"] == 400     # samples 300..699
    assert i["zero_step_status"] == 3 and i["failsafe"] == 1 and i["next_status"] == 0 and i["fault_after"] == 0
    # item 4: the thresholds saved with the state are those read back and used
    assert r["rollback_tunable"]["threshold1"] == 0.5
    assert r["rollback_tunable"]["flagged"] == 499                  # 3 N·m, samples 200..698
    # item 6: a NaN communication point is one fault, not a fault for good
    assert r["nan_time"]["fault_at_nan"] == 1 and r["nan_time"]["faults_after"] == 0     # of 299
    # item 8: corrupted bytes are refused; a forged joint count with a valid checksum is ignored
    # (the constants are the FMU's own): the instance continues exactly as the original
    c = r["corrupted_states"]
    assert c["header_n"] == c["payload_n"] == c["flipped"] == c["short"] == 3
    assert c["forged_n"] == c["forged_set"] == 0 and c["max_dr"] == 0.0
    assert c["mode"] == c["bad_param"] == 3 and c["step_after"] == 0
    # item 10: fail-safe before the first sample; 3 s of bit-identical inputs fault from 1 s on
    s = r["stale_inputs"]
    assert s["before_init"] == s["before_step"] == 1
    assert s["first_fault"] == 1000 and s["faults"] == 2000 and s["ok_after"] == 100    # of 3000, of 100
    # item 12: t + h of the last step, NULL arguments refused, nothing set or stepped after terminate
    m = r["small"]
    assert m["last_successful_time"] == pytest.approx(3.5e-3, abs=1e-15) and m["nulls"] == 16
    assert m["set_after_terminate"] == 3 and m["step_after_terminate"] == 3 and m["threshold_after"] == 7.0
    # the random sequence: whenever fault, every collision flag; without fault, finite residuals
    rnd = r["random"]
    assert rnd["calls"] == 20000 and rnd["steps"] > 5000 and rnd["violations"] == 0
    assert rnd["ok"] > 0.5 * rnd["steps"] and rnd["error"] > 0
