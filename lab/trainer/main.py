"""CLI: ``python -m lab.trainer {train,cv,report,payload-section,synth,keygen,sign,digest}`` (console
script ``ahl-trainer``; docs/learning.md; keys and signatures: docs/security.md, "Model keys").

The trainer is an offline batch command, not a service: it reads datasets, writes model artifacts
and opens no Zenoh session. What the services need of its output (the ELM forward pass, the model
kinds and the artifact format) is in shared/.

Every flag that sets a field of a settings dataclass (lab.trainer.config, lab.trainer.report.config)
takes its default from that field; a flag that feeds a function's argument, from its signature.
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import sys
import time
from pathlib import Path

import numpy as np

from lab.trainer.band import train_friction_band
from lab.trainer.config import JOINTS_2_5, CurveConfig, CVConfig, ELMConfig, InertialCVConfig
from lab.trainer.cv import cv_fast, cv_reference
from lab.trainer.fit import mse_per_output, rmse, subsample, train_fixed, train_input_extension, train_payload_predictor
from lab.trainer.inertial import (
    INERTIAL_KINDS, INERTIAL_METHODS, train_inertial_affine, train_inertial_identification,
    train_inertial_input_extension,
)
from lab.trainer.inertial_cv import cv_inertial_affine
from lab.trainer.model_space import train_model_space
from lab.trainer.report.config import SELECTIONS, TRAIN_SOURCES, UNSETTLED_POLICIES, ReportConfig
from lab.trainer.report.synthetic import make_synthetic_presets
from shared import dataset as ds
from shared.models import KINDS, NominalModel, provenance, save_artifact
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M

RESULTS_MD = "docs/results.md"      # the report's default output, and the report payload-section rewrites


def _default(cls, name: str):
    """The default of the field name of the dataclass cls."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _arg_default(fn, name: str):
    """The default of the argument name of fn."""
    return inspect.signature(fn).parameters[name].default


def _given(**values) -> dict:
    """The values given (not None or empty; 0 folds, as an empty grid, means: the default)."""
    return {k: v for k, v in values.items() if v}


def _num(v) -> str:
    """A number as the help texts write it: 1e-10, 1e-8, 1000."""
    return f"{v:g}".replace("e-0", "e-").replace("e+0", "e+")


def _bar(desc: str):
    """A tqdm progress callback (done, total) when tqdm is installed, else a quiet one."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return lambda done, total: None, lambda: None
    state = {}

    def cb(done, total):
        if "bar" not in state:
            state["bar"] = tqdm(total=total, desc=desc, file=sys.stderr)
        state["bar"].n = done
        state["bar"].refresh()

    return cb, lambda: state.get("bar") and state["bar"].close()


def _floats(s):
    return tuple(float(v) for v in s.split(","))


def _ints(s):
    return tuple(int(v) for v in s.split(","))


def _load_train(paths, split="train", with_cog=False, bands=None):
    """Settled rows of the split of every dataset: (q, tau, payload, provenance of each dataset, robot);
    payload: masses (N,) [kg], or with_cog rows (N, 4) (mass kg, CoG xyz m). ``bands``: a list the
    rows' friction band half-widths (N, 6) are appended to (NaN where one-sided).

    The datasets must come from the same robot (their manifests' robot descriptions agree)."""
    qs, ts, ps, sources, robots = [], [], [], [], []
    for p in paths:
        data = ds.read_dataset(p)
        manifest = ds.read_manifest(p)
        data = ds.select(data, data["settled"])  # a row flagged unsettled is no equilibrium
        d = ds.select(data, data["split"] == split) if split else data
        qs.append(ds.get_q(d)), ts.append(ds.get_tau(d)), ps.append(np.asarray(d["payload_kg"], float))
        if bands is not None:
            bands.append(ds.get_band(d))
        mass = ps[-1]
        if with_cog:
            ps[-1] = np.column_stack([mass, ds.get_cog(d)])
        cogs = np.unique(np.round(ds.get_cog(d), 9), axis=0) if len(d["posture_id"]) else np.zeros((0, 3))
        sources.append({"path": str(p), "content_hash": ds.content_hash(data), "split": split or "all",
                        "rows": int(len(d["posture_id"])),
                        "payload_range_kg": [float(mass.min()), float(mass.max())] if mass.size else None,
                        "payload_cogs_m": cogs[:16].tolist(), "synthetic": bool(manifest.get("config", {}).get("synthetic"))})
        robots.append(manifest.get("robot"))
    hashes = {(r or {}).get("hash") for r in robots}
    if len(hashes) > 1:
        raise SystemExit(f"the datasets come from different robots (robot hashes {sorted(map(str, hashes))}); "
                         "train on data of one robot")
    if bands is not None:
        bands[:] = [np.concatenate(bands)]
    return np.concatenate(qs), np.concatenate(ts), np.concatenate(ps), sources, robots[0]


def cmd_train(a) -> int:
    if a.kind == "nominal":
        model = NominalModel(a.payload_kg, a.payload_cog_m)
        npz, js = save_artifact(a.out, model, {"provenance": {**model.provenance, "training": {"kind": "nominal"}}})
        print(json.dumps({"weights": str(npz), "metadata": str(js), "metrics": None, **_signed(a, js)}))
        return 0
    if not a.data:
        raise SystemExit(f"--kind {a.kind} needs --data")
    inertial = a.kind in INERTIAL_KINDS   # payload rows (mass, CoG), not masses
    bands = []
    q, tau, p, sources, robot = _load_train(a.data, with_cog=inertial, bands=bands)
    band = bands[0]
    if a.max_samples and len(q) > a.max_samples:
        idx = subsample(len(q), a.max_samples, a.seed)
        q, tau, p, band = q[idx], tau[idx], p[idx], band[idx]
    cfg = ELMConfig(a.hidden, a.ridge_lambda, a.seed)
    training = {"kind": a.kind, "R": a.hidden, "lambda": a.ridge_lambda, "seed": a.seed, "n_train": int(len(q)),
                "max_samples": a.max_samples}
    if a.kind == "model_space":
        training.update(generalist_R=a.generalist_hidden, generalist_lambda=a.generalist_lambda)
    meta = {"n_train": int(len(q)), "provenance": provenance(sources, robot, training)}
    model = _fit(a, q, tau, p, band, cfg, meta)
    if a.eval:
        _evaluate(a, model, inertial)
    npz, js = save_artifact(a.out, model)
    print(json.dumps({"weights": str(npz), "metadata": str(js), "metrics": model.metadata.get("metrics"), **_signed(a, js)}))
    return 0


def _fit(a, q, tau, p, band, cfg: ELMConfig, meta: dict):
    """The model of kind a.kind (not nominal) fitted on the training rows."""
    if a.kind == "fixed":
        if np.ptp(p) > 0:
            raise SystemExit("fixed: the training data hold several payloads")
        return train_fixed(q, tau, float(p[0]), cfg, meta)
    if a.kind == "input_extension":
        return train_input_extension(q, p, tau, cfg, meta)
    if a.kind == "payload_predictor":
        return train_payload_predictor(q, tau, p, cfg, meta)
    if a.kind == "inertial_affine":
        return train_inertial_affine(q, p, tau, cfg, meta, method=a.inertial_method)
    if a.kind == "input_extension_inertial":
        return train_inertial_input_extension(q, p, tau, cfg, meta)
    if a.kind == "inertial_identification":
        return train_inertial_identification(q, p, tau, meta)
    if a.kind == "friction_band":
        if not np.isfinite(band).all():
            raise SystemExit("friction_band: the training data hold one-sided rows (band NaN); collect "
                             "two-sided (--sides 2)")
        return train_friction_band(q, p, band, cfg, meta)
    gen = ELMConfig(a.generalist_hidden, a.generalist_lambda, a.seed)
    return train_model_space(q, p, tau, cfg, gen, linear=a.kind == "model_space_linear", metadata=meta)


def _evaluate(a, model, inertial: bool) -> None:
    """train --eval: the model's metrics on the evaluation dataset, into its metadata."""
    eval_bands = []
    qe, te, pe, eval_sources, _ = _load_train([a.eval], split="test" if a.eval_split == "test" else None,
                                              with_cog=inertial, bands=eval_bands)
    if a.kind == "friction_band":
        be = eval_bands[0]
        ok = np.isfinite(be).all(axis=1)
        model.metadata["metrics"] = {"band_rmse_per_joint_nm": np.sqrt(mse_per_output(
            model.predict_band(qe[ok], pe[ok]), be[ok])).tolist(), "eval_rows": int(ok.sum())}
    elif a.kind == "payload_predictor":
        model.metadata["metrics"] = {"payload_rmse_kg": rmse(model.predict_payload(qe, te), pe)}
    else:
        model.metadata["metrics"] = {"test_mse_per_joint_nm2": mse_per_output(
            model.predict_torque(qe, pe if a.kind != "fixed" else None), te).tolist()}
    if a.kind == "model_space_linear":   # it also predicts payload (affine inversion)
        model.metadata["metrics"]["payload_rmse_kg"] = rmse(model.predict_payload(qe, te), pe)
    model.metadata["eval_datasets"] = eval_sources


def _signed(a, json_path) -> dict:
    """train --sign-key: sign the artifact just written."""
    if not a.sign_key:
        return {}
    from shared.trust import sign_artifact
    r = sign_artifact(json_path, a.sign_key)
    return {"signed_key_id": r["key_id"], "digest": r["digest"]}


def cmd_keygen(a) -> int:
    from shared.trust import TrustError, generate_key
    if a.if_missing and Path(a.key).exists():
        print(json.dumps({"key": str(a.key), "created": False}))
        return 0
    try:
        kid = generate_key(a.key, a.key_id)
    except TrustError as e:
        raise SystemExit(str(e)) from None
    print(json.dumps({"key": str(a.key), "key_id": kid, "created": True}))
    return 0


def cmd_sign(a) -> int:
    from shared.trust import TrustError, sign_artifact
    try:
        for art in a.artifacts:
            print(json.dumps(sign_artifact(art, a.key, a.key_id, a.release)))
    except (TrustError, OSError, ValueError) as e:
        raise SystemExit(f"sign: {e}") from None
    return 0


def cmd_digest(a) -> int:
    from shared.models import artifact_paths
    from shared.trust import artifact_digest
    for art in a.artifacts:
        npz, js = artifact_paths(art)
        print(json.dumps({"metadata": str(js), "digest": artifact_digest(npz.read_bytes(), json.loads(js.read_text()))}))
    return 0


def cmd_cv(a) -> int:
    if a.target == "inertial":
        return _cv_inertial(a)
    q, tau, p, _, _ = _load_train(a.data)
    if a.samples and len(q) > a.samples:
        idx = subsample(len(q), a.samples, a.seed)
        q, tau, p = q[idx], tau[idx], p[idx]
    score = (0,) if a.target == "payload" else JOINTS_2_5
    cfg = CVConfig(**_given(hidden_sizes=a.hidden_sizes, lambdas=a.lambdas, n_folds=a.folds), seed=a.seed,
                   score_outputs=score)
    if a.target == "torque":
        x, y = (q, tau) if np.ptp(p) == 0 else (np.concatenate([q, p[:, None]], axis=1), tau)
    else:
        x, y = np.concatenate([q, tau], axis=1), p
    cb, close = _bar(f"cv {a.method}")
    fn = cv_fast if a.method == "fast" else cv_reference
    res = fn(x, y, cfg, progress=cb)
    close()
    out = res.to_json()
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))
    print(json.dumps({"best": out["best"], "n_samples": out["n_samples"], "method": out["method"]}))
    return 0


def _cv_inertial(a) -> int:
    """cv --target inertial: the inertial_affine model's R, lambda and postures per condition."""
    q, tau, rows, sources, _ = _load_train(a.data, with_cog=True)
    cfg = InertialCVConfig(**_given(hidden_sizes=a.hidden_sizes, lambdas=a.lambdas, n_folds=a.folds),
                           sizes=a.sizes, seed=a.seed, estimate_postures=a.estimate_postures)
    cb, close = _bar("cv inertial_affine")
    res = cv_inertial_affine(q, rows, tau, cfg, progress=cb)
    close()
    res["datasets"] = sources
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1))
    print(json.dumps({"best": res["best"], "n_rows": res["n_rows"], "method": res["method"]}))
    return 0


def cmd_report(a) -> int:
    from lab.trainer.report.generate import generate
    cfg = ReportConfig(table_ii_repeats=a.repeats, select=a.select, parameterised_train=a.train_postures,
                       curve=CurveConfig(train_sizes_per_payload=a.sizes, n_trials=a.trials),
                       unsettled=a.unsettled, band_postures=a.band_postures, band_repeats=a.band_repeats)
    profiles = [p for p in a.profiles.split(",") if p] if a.profiles else None
    def progress(msg):
        print(time.strftime("%H:%M:%S"), msg, file=sys.stderr, flush=True)
    res = generate(a.data, a.out, cfg, progress=progress, profiles=profiles, payload_json=a.payload_json or None)
    per = res["profiles"] if profiles else {"": res}
    keys = ("torque_goals_met", "payload_rmse_kg", "synthetic", "unsettled_kept")
    print(json.dumps({p: {k: r[k] for k in keys} for p, r in per.items()} if profiles else
                     {k: res[k] for k in keys}, default=str))
    return 0


def cmd_payload_section(a) -> int:
    from lab.trainer.report.splice import splice_payload
    splice_payload(a.results, a.json)
    print(f"{a.results}: payload estimation from {a.json}")
    return 0


def cmd_synth(a) -> int:
    make_synthetic_presets(a.out, a.noise_std_nm, a.seed, a.values_per_joint)
    print(f"SYNTHETIC presets written to {a.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m lab.trainer", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for add in (_add_train, _add_keygen, _add_sign, _add_digest, _add_cv, _add_report, _add_payload_section,
                _add_synth):
        add(sub)
    return ap


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train one model and write its artifact")
    gen = _default(CurveConfig, "generalist")
    t.add_argument("--kind", choices=sorted(KINDS), default="fixed")
    t.add_argument("--data", nargs="+", default=[], help="dataset dir(s); their train split is used (not for nominal)")
    t.add_argument("--out", required=True, help="artifact stem, e.g. models/fixed_0kg")
    t.add_argument("--hidden", type=int, default=_default(ELMConfig, "n_hidden"), help="hidden units R")
    t.add_argument("--ridge-lambda", type=float, default=_default(ELMConfig, "ridge_lambda"))
    t.add_argument("--generalist-hidden", type=int, default=gen.n_hidden)
    t.add_argument("--generalist-lambda", type=float, default=gen.ridge_lambda)
    t.add_argument("--seed", type=int, default=_default(ELMConfig, "seed"))
    t.add_argument("--max-samples", type=int, default=0, help="subsample the training rows (0: all)")
    t.add_argument("--eval", help="dataset to compute metrics on")
    t.add_argument("--eval-split", choices=("test", "all"), default="test")
    t.add_argument("--payload-kg", type=float, default=_arg_default(NominalModel, "payload_kg"),
                   help="nominal: the declared payload [kg]")
    t.add_argument("--payload-cog-m", type=_floats, default=DEFAULT_PAYLOAD_COG_M, help="nominal: its CoG x,y,z [m]")
    t.add_argument("--inertial-method", choices=INERTIAL_METHODS, default=_arg_default(train_inertial_affine, "method"),
                   help="inertial_affine: per-condition readouts + affine fit, or one ridge on h(q) x (1, theta)")
    t.add_argument("--sign-key", default="", help="sign the artifact with the first key of this key file")
    t.set_defaults(fn=cmd_train)


def _add_keygen(sub) -> None:
    k = sub.add_parser("keygen", help="create a model signing key file (mode 600; never overwritten)")
    k.add_argument("--key", required=True, help="key file to create, e.g. models/default/model.key")
    k.add_argument("--key-id", default="", help="its key id (default: k<date>-<random>)")
    k.add_argument("--if-missing", action="store_true", help="do nothing when the file exists")
    k.set_defaults(fn=cmd_keygen)


def _add_sign(sub) -> None:
    g = sub.add_parser("sign", help="sign artifacts in place with a key of a key file")
    g.add_argument("--key", required=True, help="key file (KEY_ID HEX lines, mode 600)")
    g.add_argument("--key-id", default="", help="the key to sign with (default: the file's first)")
    g.add_argument("--release", type=int, default=None,
                   help="the release number signed in (default: the signing time in ms, above the previous "
                        "release); a consumer refuses a release below the one it holds")
    g.add_argument("artifacts", nargs="+", help="artifact stems, .json/.npz names or directories")
    g.set_defaults(fn=cmd_sign)


def _add_digest(sub) -> None:
    d = sub.add_parser("digest", help="print artifacts' digests (for the consumer's pinned_sha256)")
    d.add_argument("artifacts", nargs="+")
    d.set_defaults(fn=cmd_digest)


def _add_cv(sub) -> None:
    ic = InertialCVConfig()
    c = sub.add_parser("cv", help="grid search with K-fold CV")
    c.add_argument("--data", nargs="+", required=True)
    c.add_argument("--target", choices=("torque", "payload", "inertial"), default="torque",
                   help="inertial: the inertial_affine model over the datasets' (mass, CoG) conditions "
                        f"(defaults: R {','.join(map(_num, ic.hidden_sizes))}; lambda "
                        f"{','.join(map(_num, ic.lambdas))}; {ic.n_folds} folds)")
    c.add_argument("--samples", type=int, default=7500, help="random training rows used (0: all; not inertial)")
    c.add_argument("--hidden-sizes", type=_ints, default=None)
    c.add_argument("--lambdas", type=_floats, default=None)
    c.add_argument("--folds", type=int, default=None)
    c.add_argument("--sizes", type=_ints, default=ic.sizes, help="inertial: training postures per condition to "
                                                               "try, e.g. 5000,15625,0 (0: all of a fold's)")
    c.add_argument("--estimate-postures", type=int, default=ic.estimate_postures,
                   help="inertial: validation postures per payload estimate")
    c.add_argument("--seed", type=int, default=_default(CVConfig, "seed"))
    c.add_argument("--method", choices=("fast", "reference"), default="fast")
    c.add_argument("--out", help="write the full CV table as JSON")
    c.set_defaults(fn=cmd_cv)


def _add_report(sub) -> None:
    rc, curve = ReportConfig(), _default(ReportConfig, "curve")
    r = sub.add_parser("report", help="regenerate docs/results.md (learning results, one or more robot profiles)")
    r.add_argument("--profiles", default="", help="comma-separated robot profiles, e.g. ideal,ur5: the datasets "
                                                  "of profile P are read from DATA/P/<preset>, side by side; "
                                                  "without: one profile, DATA/<preset>")
    r.add_argument("--data", default="data", help="root holding the ten preset datasets (per profile with --profiles)")
    r.add_argument("--out", default=RESULTS_MD)
    r.add_argument("--repeats", type=int, default=rc.table_ii_repeats, help="Table II repeats")
    r.add_argument("--trials", type=int, default=curve.n_trials, help="Fig 8/9 trials per training-set size")
    r.add_argument("--sizes", type=_ints, default=curve.train_sizes_per_payload,
                   help="Fig 8/9 training samples per payload")
    r.add_argument("--select", choices=SELECTIONS, default=rc.select)
    r.add_argument("--train-postures", choices=tuple(TRAIN_SOURCES), default=rc.parameterised_train,
                   help="training sets of the parameterised learners and payload predictors (Fig 6-9)")
    r.add_argument("--unsettled", choices=UNSETTLED_POLICIES, default=rc.unsettled,
                   help="rows that did not settle: auto keeps them on a profile with joint friction, drops them "
                        "on a frictionless one")
    r.add_argument("--band-postures", type=int, default=rc.band_postures, help="friction band postures (0: no band)")
    r.add_argument("--band-repeats", type=int, default=rc.band_repeats, help="friction band approaches per posture")
    r.add_argument("--payload-json", default="", help="a benchmarks.bench_payload JSON: rendered as the payload "
                                                      "estimation section")
    r.set_defaults(fn=cmd_report)


def _add_payload_section(sub) -> None:
    s = sub.add_parser("payload-section", help="write the payload estimation section of a generated report "
                                               "anew from a bench_payload JSON (the rest stays as it is)")
    s.add_argument("--json", required=True, help="benchmarks.bench_payload output")
    s.add_argument("--results", default=RESULTS_MD, help="report written by lab.trainer report")
    s.set_defaults(fn=cmd_payload_section)


def _add_synth(sub) -> None:
    s = sub.add_parser("synth", help="write SYNTHETIC stand-ins of the ten presets (tests, demos)")
    s.add_argument("--out", required=True)
    s.add_argument("--noise-std-nm", type=float, default=_arg_default(make_synthetic_presets, "noise_std_nm"))
    s.add_argument("--seed", type=int, default=_arg_default(make_synthetic_presets, "seed"))
    s.add_argument("--values-per-joint", type=int, default=_arg_default(make_synthetic_presets, "values_per_joint"),
                   help="grid size n (n^6 postures per set)")
    s.set_defaults(fn=cmd_synth)


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    return a.fn(a)


if __name__ == "__main__":
    raise SystemExit(main())
