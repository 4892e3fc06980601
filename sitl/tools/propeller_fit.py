"""Fit and derivation of the propeller parameter files; comparison with measured and APC data.

``python -m sitl.tools.propeller_fit`` (``--write`` to regenerate ``params/propellers/*.toml``)

1. Fits the five quadratic section coefficients of ``apc_14x12e.toml`` (``cl_max``, ``cl_delta``,
   ``cl_alpha_per_rad``, ``cd0``, ``cd_alpha_per_rad2``) to ALL the UIUC APC 14x12E runs (static
   and every forward-flight rpm), minimising the CT and CP errors each scaled by the largest
   measured value, with the Model 6 kernel itself (:func:`sitl.physics.propeller.prop_loads`) in axial flow.
2. Derives the 14x10E, 17x8E and 14x7E blades, for which no geometry is published: the UIUC
   14x12E chord distribution ``c/R(r)`` scaled to the diameter, and the nominal-pitch helix
   ``beta(r) = atan(P / (pi D r))``; the section is the one fitted in step 1.
3. Prints CT/CP RMS errors against UIUC (14x12E) and APC PER3 (all three APC files).

The reference data (UIUC measurements, APC PER3 predictions) are copied from the team's
``shared/data`` into ``params/propellers/data/`` with their provenance in
``params/propellers/PROVENANCE.md``; ``SITL_SHARED_DATA`` points elsewhere if needed.
"""
from __future__ import annotations

import math
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from sitl.physics import propeller as P
from sitl.physics.params import PARAMS_DIR

__all__ = ["shared_data_dir", "load_uiuc_14x12", "load_per3", "model_ct_cp", "fit_section",
           "derive_blade", "errors_vs", "main"]

SECTION_KEYS = ("cl_max", "cl_delta", "cl_alpha_per_rad", "cd0", "cd_alpha_per_rad2")
UIUC_RUNS = (1997, 2498, 2504, 3004, 3005, 3504, 3507)


def shared_data_dir() -> Path:
    """``$SITL_SHARED_DATA`` when set, else ``params/propellers/data`` (the project's copy of the
    measured data, with its provenance in ``params/propellers/PROVENANCE.md``)."""
    env = os.environ.get("SITL_SHARED_DATA")
    return Path(env) if env else PARAMS_DIR / "propellers" / "data"


def _csv(path: Path) -> dict:
    a = np.genfromtxt(path, delimiter=",", names=True)
    return {k: np.atleast_1d(a[k]).astype(float) for k in a.dtype.names}


def load_uiuc_14x12(data_dir: Path | None = None) -> list[dict]:
    """UIUC APC 14x12E runs: list of ``dict(rpm, J, CT, CP, label)`` (static run: one rpm per point)."""
    d = Path(data_dir or shared_data_dir())
    runs = []
    st = _csv(d / "uiuc_apce_14x12_static.csv")
    runs.append(dict(rpm=st["rpm"], J=np.zeros_like(st["rpm"]), CT=st["CT"], CP=st["CP"], label="static"))
    for n in UIUC_RUNS:
        r = _csv(d / f"uiuc_apce_14x12_rpm{n}.csv")
        runs.append(dict(rpm=np.full_like(r["J"], float(n)), J=r["J"], CT=r["CT"], CP=r["CP"],
                         label=f"{n} rpm"))
    return runs


def load_per3(name: str, data_dir: Path | None = None) -> dict:
    """APC PER3 table ``apc_per3_<name>.csv`` as arrays (rpm, J, CT, CP, V_mps, ...)."""
    d = Path(data_dir or shared_data_dir())
    return _csv(d / f"apc_per3_{name}.csv")


def model_ct_cp(pk: np.ndarray, D: float, rpm, J, rho: float = 1.225):
    """Model CT, CP at (rpm, J) pairs in axial flow."""
    rpm = np.broadcast_to(np.asarray(rpm, float), np.shape(J))
    J = np.asarray(J, float)
    CT = np.empty(J.shape)
    CP = np.empty(J.shape)
    for i, (N, j) in enumerate(zip(rpm.ravel(), J.ravel())):
        n = N / 60.0
        om = 2 * math.pi * n
        F = P.prop_loads(om, j * n * D, 0.0, 0.0, rho, pk)
        CT.flat[i] = F[0] / (rho * n * n * D ** 4)
        CP.flat[i] = -F[3] * om / (rho * n ** 3 * D ** 5)
    return CT, CP


def _with_section(p: P.PropellerParams, x) -> P.PropellerParams:
    return replace(p, section=replace(p.section, **dict(zip(SECTION_KEYS, (float(v) for v in x)))))


def fit_section(p: P.PropellerParams, runs: list[dict]) -> tuple[P.PropellerParams, object]:
    """Least-squares fit of the quadratic section coefficients to the UIUC runs."""
    from scipy.optimize import least_squares
    rpm = np.concatenate([r["rpm"] for r in runs])
    J = np.concatenate([r["J"] for r in runs])
    CT = np.concatenate([r["CT"] for r in runs])
    CP = np.concatenate([r["CP"] for r in runs])
    sT, sP = np.max(np.abs(CT)), np.max(np.abs(CP))

    def res(x):
        q = _with_section(p, x)
        ct, cp = model_ct_cp(P.pack_propeller(q), q.diameter_m, rpm, J)
        return np.concatenate([(ct - CT) / sT, (cp - CP) / sP])

    x0 = [getattr(p.section, k) for k in SECTION_KEYS]
    lb = [0.2, 0.01, 0.3, 0.002, 0.0]
    ub = [3.0, 3.0, 20.0, 0.2, 20.0]
    sol = least_squares(res, x0, bounds=(lb, ub), x_scale="jac")
    return _with_section(p, sol.x), sol


def derive_blade(template: P.PropellerParams, diameter_in: float, pitch_in: float) -> P.GeometryTable:
    """Blade of another APC E diameter/pitch: template ``c/R(r)``, helix ``beta = atan(P/(pi D r))``."""
    g = template.geometry
    r = np.asarray(g.r_over_R)
    beta = np.degrees(np.arctan(pitch_in / (math.pi * diameter_in * r)))
    return P.GeometryTable(r_over_R=tuple(g.r_over_R), c_over_R=tuple(g.c_over_R),
                           beta_deg=tuple(float(round(b, 2)) for b in beta))


def errors_vs(pk: np.ndarray, D: float, rpm, J, CT, CP, scale_T=None, scale_P=None) -> dict:
    """RMS CT and CP errors, absolute and relative to the largest measured value."""
    ct, cp = model_ct_cp(pk, D, rpm, J)
    sT = np.max(np.abs(CT)) if scale_T is None else scale_T
    sP = np.max(np.abs(CP)) if scale_P is None else scale_P
    eT = math.sqrt(np.mean((ct - CT) ** 2))
    eP = math.sqrt(np.mean((cp - CP) ** 2))
    return dict(rms_CT=eT, rms_CP=eP, rel_CT=eT / sT, rel_CP=eP / sP, CT_model=ct, CP_model=cp)


def per3_window(t: dict, rpms=(3000, 4000, 5000, 6000)) -> dict:
    """PER3 rows at the given rpm with CT >= 0 (propeller state, the range a vehicle uses)."""
    keep = np.isin(t["rpm"], rpms) & (t["CT"] >= 0.0)
    return {k: v[keep] for k, v in t.items()}


# ------------------------------------------------------------------------------------------ TOML
def _fmt_list(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" if abs(x) < 100 else f"{x:.2f}" for x in v) + "]"


def toml_text(p: P.PropellerParams, comment: str) -> str:
    s = p.section
    lines = [f"# {line}" if line else "#" for line in comment.strip().splitlines()]
    lines += [
        f'name = "{p.name}"',
        f'source = "{p.source}"',
        f"diameter_m = {p.diameter_m:.4f}",
        f"blades = {p.blades}",
        f"hub_radius_ratio = {p.hub_radius_ratio}",
        f"nonuniform_inflow = {'true' if p.nonuniform_inflow else 'false'}",
        "",
        "[geometry]",
        f"r_over_R = {_fmt_list(p.geometry.r_over_R)}",
        f"c_over_R = {_fmt_list(p.geometry.c_over_R)}",
        f"beta_deg = {_fmt_list(p.geometry.beta_deg)}",
        "",
        "[section]  # fitted to UIUC APC 14x12E by python -m sitl.tools.propeller_fit",
        f"cl_max = {s.cl_max:.5f}",
        f"cl_delta = {s.cl_delta:.5f}",
        f"cl_alpha_per_rad = {s.cl_alpha_per_rad:.5f}",
        f"cd0 = {s.cd0:.5f}",
        f"cd_alpha_per_rad2 = {s.cd_alpha_per_rad2:.5f}",
        "# post-stall (chosen, not fitted; see docs/propeller.md): flat-plate normal-force coefficient",
        "# and the band of angle of attack (at the middle of each of 4 blade annuli) where the",
        "# quadratic polars are used; outside it they blend into the flat plate over stall_blend_deg",
        f"cd90 = {s.cd90}",
        f"alpha_attached_min_deg = {s.alpha_attached_min_deg}",
        f"alpha_attached_max_deg = {s.alpha_attached_max_deg}",
        f"stall_blend_deg = {s.stall_blend_deg}",
        "",
    ]
    return "\n".join(lines)


DERIVED = {  # file stem: (diameter in, pitch in)
    "apc_14x10e": (14.0, 10.0),
    "apc_17x8e": (17.0, 8.0),
    "apc_14x7e": (14.0, 7.0),
}


def main(argv=None) -> int:
    from sitl import cli
    ap = cli.ArgumentParser(prog="python -m sitl.tools.propeller_fit", description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help="rewrite params/propellers/*.toml")
    ap.add_argument("--no-fit", action="store_true", help="keep the section in apc_14x12e.toml")
    args = ap.parse_args(argv)
    base = P.load_propeller("apc_14x12e")
    runs = load_uiuc_14x12()
    if args.no_fit:
        fitted = base
    else:
        fitted, sol = fit_section(base, runs)
        print(f"# fit: cost {sol.cost:.3e}, {sol.nfev} evaluations, status {sol.status}")
    print("[section]")
    for k in SECTION_KEYS:
        print(f"{k} = {getattr(fitted.section, k):.5f}")
    pk = P.pack_propeller(fitted)
    D = fitted.diameter_m
    allJ = np.concatenate([r["J"] for r in runs])
    allT = np.concatenate([r["CT"] for r in runs])
    allP = np.concatenate([r["CP"] for r in runs])
    sT, sP = np.max(np.abs(allT)), np.max(np.abs(allP))
    print("\nUIUC APC 14x12E (errors relative to the largest measured CT, CP)")
    print(f"{'run':>10s} {'n':>3s} {'J range':>12s} {'rms CT':>8s} {'rms CP':>8s} {'rel CT':>7s} {'rel CP':>7s}")
    for r in runs + [dict(rpm=np.concatenate([q["rpm"] for q in runs]), J=allJ, CT=allT, CP=allP, label="all")]:
        e = errors_vs(pk, D, r["rpm"], r["J"], r["CT"], r["CP"], sT, sP)
        print(f"{r['label']:>10s} {len(r['J']):3d} {r['J'].min():5.2f}-{r['J'].max():5.2f} "
              f"{e['rms_CT']:8.4f} {e['rms_CP']:8.4f} {100 * e['rel_CT']:6.1f}% {100 * e['rel_CP']:6.1f}%")
    props = {"apc_14x12e": fitted}
    for stem, (d_in, p_in) in DERIVED.items():
        geo = derive_blade(fitted, d_in, p_in)
        props[stem] = replace(fitted, name=f"APC {d_in:g}x{p_in:g}E", diameter_m=round(d_in * 0.0254, 4),
                              geometry=geo,
                              source=f"derived: UIUC APC 14x12E c/R(r) scaled to {d_in:g} in, "
                                     f"beta = atan({p_in:g}/(pi {d_in:g} r)); section fitted to UIUC 14x12E "
                                     f"(python -m sitl.tools.propeller_fit)")
    print("\nAPC PER3 (computed by APC), rpm 3000-6000, rows with CT >= 0")
    for stem, per in (("apc_14x12e", "14x12e"), ("apc_14x10e", "14x10e"), ("apc_17x8e", "17x8e")):
        t = per3_window(load_per3(per))
        q = props[stem]
        e = errors_vs(P.pack_propeller(q), q.diameter_m, t["rpm"], t["J"], t["CT"], t["CP"])
        st = t["J"] == 0
        e0 = errors_vs(P.pack_propeller(q), q.diameter_m, t["rpm"][st], t["J"][st], t["CT"][st], t["CP"][st])
        print(f"{stem:>11s}: rms CT {e['rms_CT']:.4f} ({100 * e['rel_CT']:.1f}% of max), "
              f"rms CP {e['rms_CP']:.4f} ({100 * e['rel_CP']:.1f}%); static CT model "
              f"{e0['CT_model'].mean():.4f} vs APC {t['CT'][st].mean():.4f}, CP {e0['CP_model'].mean():.4f} "
              f"vs {t['CP'][st].mean():.4f}")
    if args.write:
        out = PARAMS_DIR / "propellers"
        for stem, q in props.items():
            text = toml_text(q, f"{q.name}: see PROVENANCE.md.  Regenerated by python -m sitl.tools.propeller_fit --write.\n"
                                "Format: docs/propeller.md.  Blade geometry as a UIUC-style table (r/R, c/R, beta);\n"
                                "the model uses its thrust-weighted mean chord and linear twist fit.")
            (out / f"{stem}.toml").write_text(text)
            print(f"wrote {out / (stem + '.toml')}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
