"""A small tuning task (hybrid control on the slanted plane, two plants, two gains) as a config with
its optimiser and its number of steps: tests/unit/studies/tuning/test_tuning.py's, also tuned by the
records', progress and command-line tests."""
from diffforce.studies.config import reader as config

SMALL = """
task = "small"
scenario = "hybrid_slanted"
duration = 0.5
control = "sampled"
[set]
k_e_model = 1000.0
[batch]
k_e = [800.0, 1200.0]
[loss]
terms = [{ kind = "ise", channel = "position", scale = 0.01 }, { kind = "ise", channel = "force", scale = 0.1 }]
[tune]
gains = ["kTp", "kNp"]
optimizer = "OPT"
steps = STEPS
checkpoint_every = 2
"""


def small_cfg(tmp_path, opt="adam", lr=0.2, steps=6):
    path = tmp_path / "small.toml"
    text = SMALL.replace("OPT", opt).replace("STEPS", str(steps))
    path.write_text(text + (f"learning_rate = {lr}\n" if opt != "lbfgs" else ""))
    return config.load(path)
