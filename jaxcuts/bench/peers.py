"""`jaxcuts bench peers`: Lightcuts and the spatial method beside Mitsuba 3 at equal time.

For each scene (`--scenes`, default the temple, the conference room and ``scenes/cbox.xml``, the
Mitsuba 3 Cornell box loaded from XML) at `--width` x `--height` (default 320x240), with the same
lights for everyone (the scene's own point lights, VPLs included, handed to Mitsuba by
`jaxcuts.to_mitsuba`: docs/design.md §9):

- **Lightcuts** and **spatial** at `--ratio` (default 2 %): the warm ``time_total_s`` (median of
  `--repeats`) and the mean relative luminance error against ``method="exact"`` on `--pixels` hit
  pixels (`jaxcuts.bench._common.error_stats`, as `jaxcuts bench pareto`).
- **Mitsuba 3's** ``direct`` integrator (emitter sampling by power, one emitter and one BSDF sample
  a hit) at ``1, 2, 4, ... --max-spp`` samples a pixel, each render timed (wall clock, all cores,
  after one untimed render), and its mean relative error on the same pixels against its own
  render at `--reference-spp` (``R``). The error of that reference itself, ``c / sqrt(R)`` by the
  fit below, is printed beside it.
- From fits to Mitsuba's rows, ``e = c spp^-b`` (log-log least squares; ``b`` is 1/2 for plain
  Monte Carlo noise, less when the error against the reference is held up by the reference's own
  noise or by heavy tails) and ``t = t0 + k spp``: the **time Mitsuba needs to reach Lightcuts'
  error** and **Mitsuba's error at Lightcuts' time**. Beyond the largest measured count ``N`` both
  are extrapolated from ``e(N)`` by ``1 / sqrt(spp)`` and marked "(extrapolated)"; the
  reference's own error is estimated the same way, ``e(N) sqrt(N / R)``.

Mitsuba renders with ``scalar_rgb`` by default: with tens of thousands of emitters (VPLs as
disks) ``llvm_ad_rgb`` (libLLVM 19) spent some 40 s on every render whatever its sample count
(docs/experiments.md), against 0.01 s a sample a pixel for ``scalar_rgb`` on the same 64x48
Cornell box. ``--variant auto`` takes ``llvm_ad_rgb`` when a libLLVM it can use is found
(``DRJIT_LIBLLVM_PATH``, else a libLLVM 16 or newer in the usual places; 14 and 15 abort in
emitter sampling); ``--variant NAME`` any. The variant is printed and stored with every row.
Writes ``peers.json`` into `--out` and prints the Markdown tables. ``--quick``: the Cornell box
XML at 64x48, 100 pixels, up to 16 spp.
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from ._common import SCENES_DIRS, error_stats, markdown_table, sample_pixels, scene_path, write_results

SCENES = ("temple", "conference", "cbox.xml")
_LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM.so.2*", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19*",
               "/usr/lib/x86_64-linux-gnu/libLLVM-19.so", "/usr/lib/llvm-*/lib/libLLVM.so*",
               "/usr/lib/x86_64-linux-gnu/libLLVM-1[6-9].so", "/usr/lib/x86_64-linux-gnu/libLLVM-2*.so")

COLUMNS = [("scene", "scene", ""), ("method", "method", ""), ("setting", "setting", ""),
           ("time_s", "s", ".3f"), ("err_mean", "error mean", ".2%"), ("err_p95", "error p95", ".2%")]
SUMMARY = [("scene", "scene", ""), ("lights", "lights", ","), ("variant", "Mitsuba variant", ""),
           ("lightcuts_s", "Lightcuts s", ".2f"), ("lightcuts_err", "Lightcuts error", ".2%"),
           ("spatial_s", "spatial s", ".2f"), ("spatial_err", "spatial error", ".2%"),
           ("mitsuba_s_at_lightcuts_err", "Mitsuba s to Lightcuts' error", ""),
           ("mitsuba_err_at_lightcuts_s", "Mitsuba error at Lightcuts' time", ""),
           ("reference_err", "Mitsuba reference's own error", ".2%")]


def choose_variant(variant: str = "auto") -> str:
    """Set a Mitsuba variant before its first use: ``llvm_ad_rgb`` with a usable libLLVM, else
    ``scalar_rgb`` (``auto``), or the one named. Returns its name."""
    if variant == "auto":
        lib = os.environ.get("DRJIT_LIBLLVM_PATH")
        if not lib:
            found = [p for g in _LLVM_GLOBS for p in sorted(glob.glob(g)) if os.path.isfile(p)]
            lib = found[0] if found else None
            if lib:
                os.environ["DRJIT_LIBLLVM_PATH"] = lib
        variant = "llvm_ad_rgb" if lib else "scalar_rgb"
    try:
        import mitsuba
    except ImportError:
        raise SystemExit("jaxcuts bench peers needs Mitsuba 3: pip install 'jaxcuts[mitsuba]'") from None
    mitsuba.set_variant(variant)
    return variant


def _load(name: str, width: int, height: int):
    import jaxcuts as jc

    p = Path(name)
    if p.suffix == ".xml" and not p.exists():  # a shipped XML scene by name
        p = next((d / p.name for d in SCENES_DIRS if (d / p.name).exists()), p)
    path = p if p.suffix == ".xml" else scene_path(name)
    scene = jc.load_scene(path, width=width, height=height)
    if scene.lights.bounded:  # Mitsuba cannot bound a VPL's 1/d^2: every renderer gets them unbounded
        scene = jc.load_scene(path, {"light.vpl.min_distance": 0}, width=width, height=height)
    return scene


def _warm(scene, method, ratio, repeats, seed):
    import jaxcuts as jc

    jc.render(scene, method, error_ratio=ratio, seed=seed)
    times, res = [], None
    for _ in range(repeats):
        res = jc.render(scene, method, error_ratio=ratio, seed=seed)
        times.append(res.stats["time_total_s"])
    return res, statistics.median(times)


def mitsuba_curve(scene, px, *, max_spp: int, reference_spp: int, seed: int = 0, log=print) -> dict:
    """Mitsuba's ``direct`` on `scene`'s lights at 1, 2, 4 ... `max_spp`: rows of (spp, seconds,
    error against its own `reference_spp` render on the flat pixels `px`) and the fits."""
    import mitsuba as mi

    import jaxcuts as jc

    d = jc.to_mitsuba(scene, spp=1, seed=seed)
    t0 = time.perf_counter()
    ms = mi.load_dict(d)
    t_load = time.perf_counter() - t0

    def render(spp, s):
        t = time.perf_counter()
        img = np.array(mi.render(ms, spp=spp, seed=s), dtype=np.float64)  # np.array waits for the JIT
        return img.reshape(-1, 3), time.perf_counter() - t

    render(1, 10_000 + seed)  # compile (llvm) and warm up
    t0 = time.perf_counter()
    ref, t_ref = render(reference_spp, 20_000 + seed)
    log(f"  {scene.name}: Mitsuba reference at {reference_spp} spp {t_ref:.1f} s (scene load {t_load:.1f} s)")
    rows = []
    spp = 1
    while spp <= max_spp:
        img, t = render(spp, seed + spp)
        err = error_stats(img[px], ref[px])
        rows.append(dict(spp=spp, time_s=t, err_mean=err.get("err_mean"), err_p95=err.get("err_p95")))
        log(f"  {scene.name} mitsuba {spp:5d} spp: {t:7.3f} s, error mean {err.get('err_mean', float('nan')):.2%}")
        spp *= 2
    return dict(rows=rows, reference_spp=reference_spp, time_reference_s=t_ref, time_load_s=t_load)


def fit(rows: list[dict], reference_spp: int) -> dict:
    """Mitsuba's error and time against samples a pixel, from its rows (``spp``, ``time_s``,
    ``err_mean``): ``e = c spp^-b`` (least squares in log-log over the measured counts) and
    ``t = t0 + k spp`` (least squares). Beyond the largest measured count ``N`` the error is
    extrapolated from ``e(N)`` by ``1 / sqrt(spp)``; the reference's own error is estimated the
    same way, ``e(N) sqrt(N / R)``."""
    s = np.array([r["spp"] for r in rows], float)
    e = np.array([r["err_mean"] for r in rows], float)
    t = np.array([r["time_s"] for r in rows], float)
    slope, intercept = np.polyfit(np.log(s), np.log(e), 1) if len(s) > 1 else (-0.5, math.log(e[0] * math.sqrt(s[0])))
    k, t_zero = np.polyfit(s, t, 1) if len(s) > 1 else (t[0] / s[0], 0.0)
    n = float(s.max())
    e_n = math.exp(intercept + slope * math.log(n))
    return dict(c=math.exp(intercept), b=-float(slope), k=max(float(k), 1e-12), t0=float(t_zero),
                spp_range=(int(s.min()), int(n)), e_n=e_n, reference_spp=reference_spp,
                reference_err=e_n * math.sqrt(n / reference_spp))


def _error_at(curve: dict, spp: float) -> float:
    lo, hi = curve["spp_range"]
    if spp <= hi:
        return curve["c"] * spp ** -curve["b"]
    return curve["e_n"] * math.sqrt(hi / spp)


def _spp_for(curve: dict, error: float) -> float:
    if error >= curve["e_n"]:
        return (curve["c"] / error) ** (1 / curve["b"]) if curve["b"] > 0 else float(curve["spp_range"][0])
    return curve["spp_range"][1] * (curve["e_n"] / error) ** 2


def pareto_rows(scene, *, pixels: int, seed: int, max_spp: int = 64, reference_spp: int = 1024,
                variant: str = "scalar_rgb", log=print) -> list[dict]:
    """`jaxcuts bench pareto --mitsuba`: Mitsuba's curve for `scene` as pareto rows (method
    "mitsuba", one per sample count; the error against Mitsuba's own reference, on the pixels
    `jaxcuts.bench.pareto.measure_scene` draws with the same `pixels` and `seed`)."""
    import jaxcuts as jc

    variant = choose_variant(variant)
    centre = np.array([[scene.camera.height // 2, scene.camera.width // 2]])
    px = sample_pixels(jc.render(scene, "exact", pixels=centre).gbuffer, pixels, seed)
    curve = mitsuba_curve(scene, px, max_spp=max_spp, reference_spp=reference_spp, seed=seed, log=log)
    res = f"{scene.camera.width}x{scene.camera.height}"
    return [dict(scene=scene.name, method="mitsuba", error_ratio=None, label=f"{r['spp']} spp", spp=r["spp"],
                 time_s=r["time_s"], err_mean=r["err_mean"], err_p95=r["err_p95"], variant=variant,
                 reference=f"mitsuba {reference_spp} spp", resolution=res) for r in curve["rows"]]


def _at(curve: dict, *, error: float | None = None, seconds: float | None = None) -> str:
    lo, hi = curve["spp_range"]
    if error is not None:
        spp = _spp_for(curve, error)
        value = f"{curve['t0'] + curve['k'] * spp:.2f}"
    else:
        spp = (seconds - curve["t0"]) / curve["k"]
        if spp < 1:
            return f"{_error_at(curve, 1):.2%} at 1 spp ({curve['t0'] + curve['k']:.2f} s; less is not a render)"
        value = f"{_error_at(curve, spp):.2%}"
    return value + (" (extrapolated)" if spp > hi else "") + f" [{spp:.3g} spp]"


def summarize(rows: list[dict], reference_spp: int) -> dict:
    """One scene's summary (Lightcuts, spatial, and Mitsuba at Lightcuts' error and time) from its
    rows (`measure`'s, or a peers.json's)."""
    by = {r["method"]: r for r in rows if not r["method"].startswith("mitsuba")}
    mits = [dict(r, spp=int(r["setting"].split()[0])) for r in rows if r["method"].startswith("mitsuba")]
    curve = fit(mits, reference_spp)
    out = dict(scene=rows[0]["scene"], lights=rows[0].get("lights"), variant=mits[0]["method"][9:-1])
    for m in ("lightcuts", "spatial"):
        if m in by:
            out[f"{m}_s"], out[f"{m}_err"] = by[m]["time_s"], by[m]["err_mean"]
    out.update(mitsuba_s_at_lightcuts_err=_at(curve, error=out["lightcuts_err"]),
               mitsuba_err_at_lightcuts_s=_at(curve, seconds=out["lightcuts_s"]),
               reference_err=curve["reference_err"], fit={k: curve[k] for k in ("c", "b", "k", "t0", "e_n")})
    return out


def measure(name, args, log=print) -> tuple[list[dict], dict]:
    import jaxcuts as jc

    t0 = time.perf_counter()
    scene = _load(name, args.width, args.height)
    log(f"  {scene.name}: {len(scene.lights):,} lights, loaded in {time.perf_counter() - t0:.1f} s")
    centre = np.array([[scene.camera.height // 2, scene.camera.width // 2]])
    px = sample_pixels(jc.render(scene, "exact", pixels=centre).gbuffer, args.pixels, args.seed)
    exact = jc.render(scene, "exact", pixels=px).pixel_values
    rows = []
    for method in ("lightcuts", "spatial"):
        res, secs = _warm(scene, method, args.ratio, max(1, args.repeats), args.seed)
        err = error_stats(res.image.reshape(-1, 3)[px], exact)
        rows.append(dict(scene=scene.name, method=method, setting=f"error ratio {args.ratio:g}", time_s=secs,
                         err_mean=err.get("err_mean"), err_p95=err.get("err_p95"), reference="exact"))
        log(f"  {scene.name} {method}: {secs:.2f} s, error mean {err.get('err_mean'):.2%}")
    curve = mitsuba_curve(scene, px, max_spp=args.max_spp, reference_spp=args.reference_spp, seed=args.seed,
                          log=log)
    for r in curve["rows"]:
        rows.append(dict(scene=scene.name, method=f"mitsuba ({args.variant})", setting=f"{r['spp']} spp",
                         time_s=r["time_s"], err_mean=r["err_mean"], err_p95=r["err_p95"],
                         reference=f"mitsuba {args.reference_spp} spp"))
    for r in rows:
        r["lights"] = len(scene.lights)
    return rows, summarize(rows, args.reference_spp)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="jaxcuts bench peers", description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=list(SCENES), help="scene names, TOML or Mitsuba XML files")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--ratio", type=float, default=0.02, help="error ratio of Lightcuts and spatial")
    p.add_argument("--pixels", type=int, default=500, help="pixels the errors are measured on")
    p.add_argument("--max-spp", type=int, default=64, help="Mitsuba's largest sample count (powers of two)")
    p.add_argument("--reference-spp", type=int, default=1024, help="samples of Mitsuba's own reference")
    p.add_argument("--repeats", type=int, default=2, help="timed jaxcuts renders (median)")
    p.add_argument("--variant", default="scalar_rgb",
                   help="Mitsuba variant (default scalar_rgb; auto: llvm_ad_rgb if a libLLVM >= 16 is found)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=".", help="directory for peers.json (default: .)")
    p.add_argument("--quick", action="store_true", help="smoke run: cbox.xml at 64x48, 100 pixels, up to 16 spp")
    p.add_argument("--from-json", default=None, help="only print the tables of a peers.json written before")
    args = p.parse_args(argv)
    if args.from_json:
        import json

        data = json.loads(Path(args.from_json).read_text())
        scenes = list(dict.fromkeys(r["scene"] for r in data["rows"]))
        summaries = [summarize([r for r in data["rows"] if r["scene"] == n], data["reference_spp"]) for n in scenes]
        print(markdown_table(summaries, SUMMARY) + "\n\n" + markdown_table(data["rows"], COLUMNS))
        return 0
    if args.quick:
        args.scenes, args.width, args.height = ["cbox.xml"], 64, 48
        args.pixels, args.max_spp, args.reference_spp, args.repeats = 100, 16, 128, 1
    from .._config import maybe_enable_compilation_cache

    maybe_enable_compilation_cache()
    args.variant = choose_variant(args.variant)
    lib = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    print(f"Mitsuba variant: {args.variant}" + (f" (DRJIT_LIBLLVM_PATH={lib})" if "llvm" in args.variant else ""),
          flush=True)
    t_all = time.perf_counter()
    rows, summaries = [], []
    for name in args.scenes:
        r, s = measure(name, args, log=lambda m: print(m, flush=True))
        rows += r
        summaries.append(s)
    print()
    print(markdown_table(summaries, SUMMARY))
    print()
    print(markdown_table(rows, COLUMNS))
    print(f"\n{args.width}x{args.height}, total {time.perf_counter() - t_all:.0f} s. jaxcuts: warm time_total_s, "
          f"error against exact on {args.pixels} pixels; Mitsuba: wall clock of mi.render, error against its "
          f"own {args.reference_spp}-spp render on the same pixels; the equal-error and equal-time figures "
          f"follow e = c spp^-b and t = t0 + k spp fitted to Mitsuba's rows, beyond its largest spp "
          f"e(N) sqrt(N / spp).")
    write_results(Path(args.out) / "peers.json", dict(benchmark="peers", width=args.width, height=args.height,
                                                       ratio=args.ratio, pixels=args.pixels, variant=args.variant,
                                                       max_spp=args.max_spp, reference_spp=args.reference_spp,
                                                       rows=rows, summaries=summaries))
    print(f"wrote {Path(args.out) / 'peers.json'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
