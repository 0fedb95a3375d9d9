"""The controller: desired signals v_d(t), f_d(t) (signals) and the control laws (controllers)."""
from diffforce.control import operational  # noqa: E402,F401  (so the registry holds control/deployed.py's laws however it is reached)
