"""The accuracy benchmark's frontier and its summary sentence (``volrend bench accuracy``)."""

from volrend_app.bench_accuracy import default_place, pareto


def _result(points):
    rows = [{"label": label, "ms": ms, "rmse": rmse, "default": label == "default"} for label, ms, rmse in points]
    front = pareto([(r["ms"], r["rmse"]) for r in rows])
    return {"name": "case", "rows": rows, "frontier": front}


def test_frontier_keeps_only_undominated_points():
    res = _result([("fast", 10.0, 3.0), ("default", 20.0, 1.0), ("slow_bad", 40.0, 2.0), ("slow_good", 50.0, 0.5)])
    labels = {res["rows"][i]["label"] for i in res["frontier"]}
    assert labels == {"fast", "default", "slow_good"}


def test_default_place_names_real_trade_offs_only():
    # "jitter" is within the 5 % timing noise of the default but less accurate: it stays on
    # the frontier, yet it is neither a faster nor a more accurate alternative
    res = _result([("fast", 10.0, 3.0), ("default", 20.0, 1.0), ("jitter", 20.8, 1.5), ("accurate", 30.0, 0.4)])
    assert any(res["rows"][i]["label"] == "jitter" for i in res["frontier"])
    text = default_place(res)
    assert "the most accurate faster point, fast, saves 50 %" in text
    assert "the fastest more accurate point, accurate, costs 1.5× the time for 60 % less RMSE" in text
    assert "jitter" not in text
