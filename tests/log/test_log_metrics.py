"""MetricsAccumulator on hand-made messages: what summary.json reports, and NaN (live) ≡ null (recorded)."""

import json
import math

from qmhil.recording.writer import encode
from qmhil.runner.metrics import MetricsAccumulator

MS = 1_000_000


def _messages(bad: float):
    """Two vehicles, 3 s: plant ticks at 1 kHz, supervisor 100 Hz, agents 200 Hz; vehicle 1 diverges at 2 s."""
    out = []
    for k in range(3000):
        t = k * MS
        if k % 10 == 0:
            out.append(("truth/object", t, {"p_W": [0.0, 0.0, -1.0 + 0.001], "v_W": [0, 0, 0], "q_WO": [1, 0, 0, 0]}))
            out.append(("supervisor/allocation", t, {"feasible": k != 500, "residual": 0.0, "solve_us": 100.0 + k % 7,
                                                     "wrench": [0.0] * 6, "m_hat": 0.4, "forces": [[0, 0, 0]] * 2}))
            out.append(("object/reference", t, {"p_W": [0.0, 0.0, -1.0], "v_W": [0, 0, 0]}))
        if k % 5 == 0:
            f1 = [bad, bad, bad] if k >= 2000 else [0.0, 1.0, 0.0]
            out.append(("truth/contacts", t, {"f_e_W": [[1.0, 0.0, 0.0], f1]}))
            for i in range(2):
                out.append((f"vehicle/{i}/status", t, {"f_d_W": [1.1, 0.0, 0.0] if i == 0 else [0.0, 1.0, 0.0],
                                                       "f_hat_W": [1.0, 0.0, 0.2], "f_lpf_W": [1.0, 0.0, 0.0]}))
        engaged = [True, not (1200 <= k < 1500)]
        margin = bad if k >= 2000 else 0.5 - k * 1e-4
        out.append(("truth/tick", t + MS, {"engaged": engaged, "margin_min_N": margin, "env_contact": False,
                                           "slip_events": k // 1000, "contact_losses": 1 if k >= 1200 else 0}))
    return out


def _summary(msgs):
    m = MetricsAccumulator(2)
    for topic, t, p in msgs:
        m.on_message(topic, t, p)
    m.on_message("run/end", 3000 * MS, {"wall_s": 1.5, "duration_s": 3.0, "steps": 3000})
    return m.summary()


def test_summary_values():
    s = _summary(_messages(0.0))
    assert s["duration_s"] == 3.0 and s["realtime_factor"] == 2.0
    assert math.isclose(s["object_pos_err_rms_m"], 0.001) and math.isclose(s["object_pos_err_max_m"], 0.001)
    assert math.isclose(s["force_err_rms_n"][0], 0.1)
    assert s["allocation_infeasible_ticks"] == 1 and s["slip_events"] == 2 and s["contact_losses"] == 1
    assert s["new_contacts_s"] == [1.501]  # vehicle 1 re-engages at the tick stamped 1.501 s
    assert s["min_friction_margin"] == 0.0  # the "bad" margin from 2 s on is 0 here
    assert s["allocation_solve_us_p50"] == 103.0
    assert s["final_mass_estimate_kg"] == 0.4


def test_nan_live_equals_null_recorded_and_reports_none():
    live = _messages(math.nan)
    recorded = [(t, n, json.loads(encode(p))) for t, n, p in live]  # what the file gives back: NaN → null
    assert any(p.get("margin_min_N", 0.0) is None for _, _, p in recorded)
    a, b = _summary(live), _summary(recorded)
    assert a == b
    assert a["force_err_rms_n"][1] is None and a["estimator_err_rms_n"][1] is None
    assert a["force_err_rms_n"][0] is not None
    assert math.isclose(a["min_friction_margin"], 0.5 - 1999e-4)  # a diverged tick's margin is skipped
    json.dumps(a, allow_nan=False)  # summary.json stays valid JSON
