"""The study's report on a table of known speeds, and a one-pulse study that resumes."""

import json
import math

import numpy as np
import pytest

from jaxwave.study import claims_markdown, report, study


def member_rows(b=0.18, scatter=0.02):
    """Per-packing rows of two packings: v = 100 P^b (1 +- scatter), v_S = v_P, v_y / v_x = 2."""
    rows = []
    for member, sign in ((0, 1), (1, -1)):
        for kind in ("P", "S"):
            for p in (100.0, 1e3, 1e4):
                for a in (1e-3, 2e-3):
                    v = 100.0 * (p + 10.0) ** b * (1 + sign * scatter)
                    rows.append(dict(column=f"seed-{p:g}Pa", member=member, kind=kind, amplitude=a,
                                     confining_pressure=p, stable_pressure=p + 10.0, speed_below_top=v,
                                     bins_below_top=10, vy_over_vx=2.0, wave_speed=v, wave_speed_fit=v,
                                     induced_pressure=10.0, induced_pressure_piston=10.0))
    return rows


def test_report_has_means_with_errors_weighted_fits_and_verdicts(tmp_path):
    result = report(member_rows(), tmp_path)
    first = result["means"][0]
    v = 100.0 * 110.0 ** 0.18
    assert first["n_members"] == 2 and first["speed_below_top"] == pytest.approx(v, rel=1e-12)
    assert first["speed_below_top_error"] == pytest.approx(np.std([1.02 * v, 0.98 * v], ddof=1) / math.sqrt(2))
    fit = result["fits"].fits["P"]
    assert fit.b == pytest.approx(0.18, rel=1e-9) and fit.chi2_reduced is not None   # weighted by the errors
    verdicts = [c["verdict"] for c in result["claims"]]
    assert verdicts == ["does not hold", "holds", "holds", "holds"]   # 0.18 > the 0.05 "flat" limit
    for name in ("ensemble.csv", "fits.json", "claims.json", "fig4-p-speed.png", "fig5-s-speed.png",
                 "fig7-speed-vs-stable.png"):
        assert (tmp_path / name).stat().st_size > 100, name
    written = json.loads((tmp_path / "claims.json").read_text())
    assert written["n_pulses"] == len(member_rows()) and written["n_members"] == 2
    table = claims_markdown({"frictionless": written, "mindlin": written})
    assert table.count("\n| ") == 4 and "**holds**" in table    # a row per claim
    assert "24 pulses on 2 packing(s) per pulse of the grid" in table
    assert all(line.count(" | ") == 2 for line in table.splitlines() if line.startswith("| ")), table  # |v| escaped


def test_a_grid_with_more_packings_for_some_pulses_says_the_fewest_and_the_most(tmp_path):
    rows = member_rows()
    third = [dict(r, member=2) for r in rows if r["amplitude"] == rows[0]["amplitude"]]
    report(rows + third, tmp_path)
    written = json.loads((tmp_path / "claims.json").read_text())
    assert (written["n_members"], written["n_members_fewest"]) == (3, 2)
    assert f"{len(rows) + len(third)} pulses on 2-3 packing(s) per pulse of the grid" in \
        claims_markdown({"mindlin": written})


def test_bad_friction_setting_is_refused_before_any_pulse(tmp_path, no_runs):
    with pytest.raises(ValueError, match="frictions must be among frictionless, mindlin"):
        study(tmp_path, frictions=("coulomb",))


@pytest.mark.slow
def test_one_pulse_study_writes_its_setting_and_resumes(tmp_path, monkeypatch):
    import importlib
    options = dict(pressures=(1000,), amplitudes=(1e-3,), kinds=("P",), frictions=("frictionless",), ensemble=1,
                   duration=3e-3, progress=False)
    first = study(tmp_path, **options)["frictionless"]
    assert len(first["rows"]) == 1 and first["rows"][0]["speed_below_top"] > 100   # reached the bins below the top
    assert json.loads((tmp_path / "frictionless" / "claims.json").read_text())["claims"][3]["verdict"] == "not measured"
    sweep_module = importlib.import_module("jaxwave.sweep")
    monkeypatch.setattr(sweep_module, "pulses", lambda *a, **k: pytest.fail("a finished pulse ran again"))
    again = study(tmp_path, **options)["frictionless"]
    assert again["rows"][0]["wave_speed_fit"] == pytest.approx(first["rows"][0]["wave_speed_fit"], rel=1e-12)
    assert (tmp_path / "claims.md").exists()


def test_each_amplitude_runs_its_duration_and_weak_ones_against_a_control(tmp_path, monkeypatch):
    import importlib
    calls = []

    def record(columns, amplitudes, kinds, **options):
        calls.append((tuple(amplitudes), options["duration"], options["subtract_control"]))
        return []
    monkeypatch.setattr(importlib.import_module("jaxwave.sweep"), "sweep", record)
    monkeypatch.setattr(importlib.import_module("jaxwave.study"), "report", lambda rows, folder: {})
    study(tmp_path, amplitudes=(1e-5, 5e-5, 1e-3, 1e-2), frictions=("frictionless",), progress=False)
    assert calls == [((1e-5, 5e-5), 16e-3, True), ((1e-3,), 10e-3, False), ((1e-2,), 4e-3, False)]


def test_weak_method_times_only_the_control_subtracted_amplitudes(tmp_path, monkeypatch, no_runs):
    import importlib
    calls = []

    def record(columns, amplitudes, kinds, **options):
        calls.append((tuple(amplitudes), options["subtract_control"], options.get("method")))
        return []
    monkeypatch.setattr(importlib.import_module("jaxwave.sweep"), "sweep", record)
    monkeypatch.setattr(importlib.import_module("jaxwave.study"), "report", lambda rows, folder: {})
    study(tmp_path, amplitudes=(1e-5, 1e-3), frictions=("frictionless",), progress=False)   # the default
    study(tmp_path, amplitudes=(1e-5, 1e-3), frictions=("frictionless",), weak_method=None, progress=False)
    assert calls == [((1e-5,), True, "momentum"), ((1e-3,), False, None), ((1e-5,), True, None), ((1e-3,), False, None)]
    with pytest.raises(ValueError, match=r"weak_method must be one of \('peak', 'soft', 'rise', 'momentum'\)"):
        study(tmp_path, frictions=("frictionless",), weak_method="front", progress=False)
