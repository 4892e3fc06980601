"""Propeller model against measurements (UIUC APC 14x12E) and APC's own PER3 predictions.

Data: the project's copy in params/propellers/data (provenance in params/propellers/PROVENANCE.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import sitl.physics.propeller as P
import sitl.tools.propeller_fit as F

DATA = F.shared_data_dir()


def test_reference_data_present():
    """The validation below must never silently skip: the data ship with the project."""
    assert (DATA / "uiuc_apce_14x12_static.csv").is_file(), DATA


def test_uiuc_14x12_static_and_all_forward_runs():
    """RMS error of CT and CP over J for every UIUC run within 10 % of the largest measured value."""
    prop = P.Propeller("apc_14x12e")
    runs = F.load_uiuc_14x12()
    sT = max(np.max(np.abs(r["CT"])) for r in runs)
    sP = max(np.max(np.abs(r["CP"])) for r in runs)
    print(f"\nUIUC APC 14x12E: CT, CP RMS errors (relative to max measured CT {sT:.4f}, CP {sP:.4f})")
    allrpm, allJ, allT, allP = [], [], [], []
    for r in runs:
        e = F.errors_vs(prop.pk, prop.diameter_m, r["rpm"], r["J"], r["CT"], r["CP"], sT, sP)
        print(f"  {r['label']:>9s}  J {r['J'].min():.2f}-{r['J'].max():.2f}: CT rms {e['rms_CT']:.4f} "
              f"({100 * e['rel_CT']:.1f}%)  CP rms {e['rms_CP']:.4f} ({100 * e['rel_CP']:.1f}%)")
        assert e["rel_CT"] < 0.10 and e["rel_CP"] < 0.10
        allrpm.append(r["rpm"]), allJ.append(r["J"]), allT.append(r["CT"]), allP.append(r["CP"])
    e = F.errors_vs(prop.pk, prop.diameter_m, np.concatenate(allrpm), np.concatenate(allJ),
                    np.concatenate(allT), np.concatenate(allP), sT, sP)
    print(f"  all runs: CT rms {100 * e['rel_CT']:.1f}%, CP rms {100 * e['rel_CP']:.1f}% of max")
    assert e["rel_CT"] < 0.10 and e["rel_CP"] < 0.10
    # the errors over J of one forward run, for the record
    r = runs[4]
    ct, cp = F.model_ct_cp(prop.pk, prop.diameter_m, r["rpm"], r["J"])
    print(f"  {r['label']}: J  CT meas/model  CP meas/model")
    for j, a, b, c, d in zip(r["J"], r["CT"], ct, r["CP"], cp):
        print(f"    {j:.3f}  {a:.4f} {b:.4f}  {c:.4f} {d:.4f}")


def test_fit_reproduces_the_file():
    """The section block of apc_14x12e.toml is the least-squares optimum (python -m sitl.tools.propeller_fit)."""
    base = P.load_propeller("apc_14x12e")
    fitted, sol = F.fit_section(base, F.load_uiuc_14x12())
    for k in F.SECTION_KEYS:
        assert getattr(fitted.section, k) == pytest.approx(getattr(base.section, k), rel=2e-3, abs=2e-4), k


@pytest.mark.parametrize("stem,per3,bound", [("apc_14x12e", "14x12e", 0.30),
                                             ("apc_14x10e", "14x10e", 0.20),
                                             ("apc_17x8e", "17x8e", 0.15)])
def test_against_apc_per3(stem, per3, bound):
    """APC's computed PER3 tables, 3000-6000 rpm, CT >= 0: looser bounds (PER3 is a prediction,
    and for the 14x12E it disagrees with the UIUC measurements by more than the model does)."""
    prop = P.Propeller(stem)
    t = F.per3_window(F.load_per3(per3))
    e = F.errors_vs(prop.pk, prop.diameter_m, t["rpm"], t["J"], t["CT"], t["CP"])
    print(f"\n{stem} vs APC PER3: CT rms {e['rms_CT']:.4f} ({100 * e['rel_CT']:.1f}% of max), "
          f"CP rms {e['rms_CP']:.4f} ({100 * e['rel_CP']:.1f}%)")
    for rpm in (3000, 6000):
        k = t["rpm"] == rpm
        sel = np.flatnonzero(k)[::5]
        for i in sel:
            print(f"   {rpm} rpm J {t['J'][i]:.2f}: CT APC {t['CT'][i]:.4f} model {e['CT_model'][i]:.4f}   "
                  f"CP APC {t['CP'][i]:.4f} model {e['CP_model'][i]:.4f}")
    assert e["rel_CT"] < bound and e["rel_CP"] < bound


def test_per3_versus_uiuc_for_context():
    """How far APC's own prediction is from the UIUC measurement of the same 14x12E (context for the
    PER3 bounds above): PER3 at 3000 rpm interpolated at the UIUC 3004/3005 rpm J points."""
    t = F.load_per3("14x12e")
    k = t["rpm"] == 3000
    runs = [r for r in F.load_uiuc_14x12() if r["label"] in ("3004 rpm", "3005 rpm")]
    J = np.concatenate([r["J"] for r in runs])
    CT = np.concatenate([r["CT"] for r in runs])
    CP = np.concatenate([r["CP"] for r in runs])
    eT = math.sqrt(np.mean((np.interp(J, t["J"][k], t["CT"][k]) - CT) ** 2)) / np.max(CT)
    eP = math.sqrt(np.mean((np.interp(J, t["J"][k], t["CP"][k]) - CP) ** 2)) / np.max(CP)
    print(f"\nPER3 vs UIUC 14x12E near 3000 rpm: CT rms {100 * eT:.1f}%, CP rms {100 * eP:.1f}% of max")
    assert eT > 0.05          # the prediction really is off the measurement by more than the model
