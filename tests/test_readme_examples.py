"""The README's Python examples run as written (the code a newcomer copies first), in a
fresh process, and give results consistent with the library's own checks. Slow: the
second example runs Alg. 1 at the paper's size, a growth of 10^5 evaluations and a
certification of 10^6 samples."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHECKS = '''
import json, numpy as np
out = {}
out["tip_is_vmapped_tip"] = bool(np.allclose(tips[0], tip, rtol=0, atol=1e-14))
out["block1_forces_vacuum"] = bool(np.all(np.asarray(f) <= 0)) and bool(np.all(feasible))
lb, ub = (np.asarray(x) for x in grown.box)
qt = np.asarray(scenario.target_configurations)
out["grown_found"] = bool(grown.status == p.Status.FOUND)
out["grown_contains_targets"] = bool(np.all((qt >= lb) & (qt <= ub)))
out["grown_inside_limits"] = bool(np.all(lb >= np.asarray(scenario.lower)) and np.all(ub <= np.asarray(scenario.upper)))
out["alg1_status_known"] = bool(alg1.status in (p.Status.FOUND, p.Status.NO_CANDIDATE))
out["cert_certified"] = bool(cert.certified)
out["cert_samples"] = int(cert.n_samples)
out["path_in_box"] = bool(np.all((np.asarray(path.waypoints) >= lb - 1e-12) & (np.asarray(path.waypoints) <= ub + 1e-12)))
print("README_EXAMPLES " + json.dumps(out))
'''


def _blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_the_readme_has_the_examples_this_test_runs():
    blocks = _blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2 and "grow_box" in blocks[1] and "certify_box" in blocks[1]


@pytest.mark.slow
def test_the_readme_examples_run_as_written():
    code = "\n".join(_blocks((ROOT / "README.md").read_text())) + CHECKS
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.split("README_EXAMPLES ", 1)[1])
    assert out["tip_is_vmapped_tip"] and out["block1_forces_vacuum"], out
    assert out["grown_found"] and out["grown_contains_targets"] and out["grown_inside_limits"], out
    assert out["alg1_status_known"], out
    assert out["cert_certified"] and out["cert_samples"] >= 10**6, out
    assert out["path_in_box"], out
