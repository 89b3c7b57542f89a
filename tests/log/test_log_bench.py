"""The ``qmhil bench log`` synthesiser writes what a real run writes, and the measurement runs."""

from collections import Counter

from qmhil.bench.log import CONFIGS, measure_summary, synthesise
from qmhil.config import load_scenario
from qmhil.log.summary import recompute
from qmhil.recording import Recording


def test_synthetic_recording_has_the_real_topics_and_rates(fig5_out, tmp_path):
    path = tmp_path / "syn.mcap"
    n = synthesise(path, minutes=1.0 / 60)  # 1 s of the 6-vehicle transport team
    real = Counter(m.topic for m in Recording(fig5_out / "run.mcap").messages())
    syn = Counter(m.topic for m in Recording(path).messages())
    assert sum(syn.values()) == n
    vehicles = {t for t in syn if t.startswith("/vehicle/")}
    assert len(vehicles) == 6
    assert set(syn) - vehicles == {t for t in real if not t.startswith("/vehicle/")}
    # both 1 s long; the per-tick truth comes at the agent rate, the allocation at the supervisor's, the plant's
    # full truth every 10th plant tick and the scene at 20 Hz
    fig5, team = load_scenario(CONFIGS / "paper_fig5.toml").rates, load_scenario(CONFIGS / "transport6.toml").rates
    per_agent, per_sup = team.agent_hz / fig5.agent_hz, team.supervisor_hz / fig5.supervisor_hz
    scale = {"/truth/tick": per_agent, "/truth/contacts": per_agent, "/plant/truth": 1.0,
             "/supervisor/allocation": per_sup, "/scene": 1.0}
    for t, k in scale.items():
        assert syn[t] == round(real[t] * k), t
    s = recompute(path)
    assert s["scenario"] == "transport6" and len(s["force_err_rms_n"]) == 6
    m = measure_summary(path)
    assert 0 < m["peak_rss_mb"] < 300
