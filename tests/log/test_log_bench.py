"""The ``qmhil bench log`` synthesiser writes what a real run writes, and the measurement runs."""

from collections import Counter

from qmhil.bench.log import measure_summary, synthesise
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
    for t in ("/truth/tick", "/truth/contacts", "/supervisor/allocation", "/plant/truth", "/scene"):
        assert syn[t] == real[t], t  # both 1 s long
    s = recompute(path)
    assert s["scenario"] == "transport6" and len(s["force_err_rms_n"]) == 6
    m = measure_summary(path)
    assert 0 < m["peak_rss_mb"] < 300
