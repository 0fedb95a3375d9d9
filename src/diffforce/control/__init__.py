"""The controller: desired signals v_d(t), f_d(t) (signals) and the control laws (controllers)."""
