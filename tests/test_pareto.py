"""`jaxcuts bench pareto` (docs/benchmarks.md): a smoke run at 32x24 and the redraw from JSON."""

import json

import pytest


@pytest.mark.slow
def test_pareto_quick_covers_every_method_and_ratio(tmp_path):
    from jaxcuts.bench import pareto

    assert pareto.main(["--quick", "--out", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "pareto.json").read_text())
    rows = d["rows"]
    assert [(r["method"], r["error_ratio"]) for r in rows] == [
        (m, e) for m in pareto.METHODS for e in (0.01, 0.04)]
    for r in rows:
        assert r["scene"] == "cornell" and r["resolution"] == "32x24"
        assert r["time_s"] > 0 and r["stats"]["compile_s"] == 0  # timed warm
        assert 0 < r["err_mean"] <= r["err_p95"] < 0.2 and 40 <= r["err_pixels"] <= 50
    lc = {r["error_ratio"]: r for r in rows if r["method"] == "lightcuts"}
    assert lc[0.01]["err_mean"] < lc[0.04]["err_mean"] and lc[0.01]["cut"] > lc[0.04]["cut"]
    png = tmp_path / "pareto.png"
    assert png.stat().st_size > 10_000
    png.unlink()
    assert pareto.main(["--from-json", str(tmp_path / "pareto.json"), "--out", str(tmp_path)]) == 0
    assert png.stat().st_size > 10_000


def test_pareto_rejects_a_ratio_given_in_percent(capsys):
    from jaxcuts.bench import pareto

    with pytest.raises(SystemExit) as e:
        pareto.main(["--ratios", "2"])
    assert e.value.code == 2 and "--ratios" in capsys.readouterr().err
