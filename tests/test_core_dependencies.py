"""The library's core imports without the notebooks' front end: ipywidgets is the notebooks' extra, not a dependency."""

import subprocess
import sys

CORE = ["ekfslam_edu", "ekfslam_edu.models.measurement", "ekfslam_edu.filter.slam", "ekfslam_edu.filter.build",
        "ekfslam_edu.association.jcbb", "ekfslam_edu.runs.pipeline", "ekfslam_edu.runs.mrclam_run",
        "ekfslam_edu.runs.commands"]


def test_the_core_imports_and_runs_without_ipywidgets():
    # sys.modules[name] = None makes every later `import name` raise ImportError, as if it were not installed
    code = ("import sys; sys.modules['ipywidgets'] = None\n"
            + "".join(f"import {m}\n" for m in CORE)
            + "from ekfslam_edu import EKFSLAM\n"
            "s = EKFSLAM(pose=(0.0, 0.0, 0.0), wheelbase=0.3, k=0.1, k_r=0.05, k_phi=0.05)\n"
            "s.predict(0.1, 0.12); s.update(7, 1.0, 0.2)\n"
            "assert 'ipywidgets' not in {m.split('.')[0] for m in sys.modules if sys.modules[m] is not None}\n"
            "print(len(s.landmarks))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"
