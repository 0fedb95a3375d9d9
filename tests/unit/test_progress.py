"""Progress that never goes silent, and a tune whose report is interrupted keeps its gains."""
import json
import subprocess
import sys

import pytest

from diffforce.studies.tuning import loop as tuning
from diffforce.studies.tuning import margins

ALARM = (b"E1221 15:29:34.123456   1234 slow_operation_alarm.cc:73] \n\n" + b"*" * 32 + b"\n"
         b"[Compiling module jit_tuning_value_and_grad] Very slow compile? If you want to file a bug, run with envvar "
         b"XLA_FLAGS=--xla_dump_to=/tmp/foo and attach the results.\n" + b"*" * 32 + b"\n")


def test_xla_alarms_are_folded_into_the_phase_line_and_other_errors_pass():
    code = ("import os, sys\nfrom diffforce import progress\n"
            "with progress.fold_xla_alarms():\n"
            "    with progress.phase('compiling the loss'):\n"
            f"        os.write(2, {ALARM!r})\n"
            "        os.write(2, b'E1221 other.cc:1] a real error\\n')\n"
            "    print('after the phase', file=sys.stderr)\n")
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stderr
    assert "Very slow compile" not in err and "slow_operation_alarm" not in err and "****" not in err
    assert "a real error" in err and "after the phase" in err
    assert "compiling the loss: done in 0 s (a slow compile)" in err
    assert err.index("compiling the loss ...") < err.index("compiling the loss: done")


@pytest.mark.slow
def test_a_tune_writes_its_gains_before_the_report(tmp_path, monkeypatch):
    from tuning_configs import small_cfg
    cfg = small_cfg(tmp_path, "adam", steps=2)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(margins, "report", interrupted)
    with pytest.raises(KeyboardInterrupt):
        tuning.tune(cfg, tmp_path / "run", progress=False)
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    assert saved["stability"] is None and saved["report_s"] is None and saved["evaluations"] == 2
    assert "gains:" in (tmp_path / "run" / "gains.yaml").read_text()
