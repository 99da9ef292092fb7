"""How much of the real DBAT photographs' larger sigma0 a camera's processing explains:
the synthetic twin of the sheet (studies/calibration-sheet.toml) photographed through
the steps of a compact camera's pipeline one at a time, ending at
studies/calibration-sheet-jpeg.toml (Bayer mosaic, sRGB tone curve, JPEG at quality 75).
All variants share one render (the cache); each is measured and adjusted as the study
does. Prints sigma0 in pixels beside the real photographs' (docs/study.md).

    .venv/bin/python bench/bench_sheet_imaging.py [--out DIR]
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

REAL_SIGMA0_PX = 0.1621   # kembla's measurements of the real photographs, adjusted by kembla (docs/measure.md)

STEPS = [  # (name, what to set in [render.sensor] of calibration-sheet-jpeg.toml)
    ("the camera's sensor, linear 12-bit", {"bayer": None, "tone": None, "jpeg_quality": None}),
    ("+ Bayer mosaic, demosaiced", {"tone": None, "jpeg_quality": None}),
    ("+ sRGB tone curve", {"jpeg_quality": None}),
    ("+ JPEG, quality 75 (calibration-sheet-jpeg.toml)", {}),
]


def variant(text: str, drop: dict) -> str:
    """The JPEG study's text with the named [render.sensor] fields removed."""
    for key in drop:
        text = re.sub(rf"^{key} = .*\n", "", text, flags=re.M)
    return text


def main(argv=None) -> int:
    from kembla.experiments.study import run_study
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "out" / "bench-sheet-imaging"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    linear = run_study(ROOT / "studies" / "calibration-sheet.toml", out / "linear", report=False)
    rows.append(("the twin as shipped: linear 16-bit", linear))
    base = (ROOT / "studies" / "calibration-sheet-jpeg.toml").read_text()
    shutil.copy(ROOT / "studies" / "calibration-sheet-targets.csv", out / "calibration-sheet-targets.csv")
    for k, (name, drop) in enumerate(STEPS):  # a loop over variants (few)
        study = out / f"step{k}.toml"
        study.write_text(variant(base, drop))
        if k and (out / "step0" / "render" / "cache").exists() and not (out / f"step{k}" / "render").exists():
            shutil.copytree(out / "step0" / "render" / "cache", out / f"step{k}" / "render" / "cache")
        t0 = time.perf_counter()
        rows.append((name, run_study(study, out / f"step{k}", report=False)))
        print(f"  {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    print(f"{'variant':52s} {'obs':>5s} {'sigma0':>7s} {'sigma0 px':>9s} {'resid px':>8s} {'total px':>8s} verdict")
    for name, s in rows:
        b = s["error_budget"]
        print(f"{name:52s} {s['n_observations']:5d} {s['sigma0']:7.3f} {s['image_sigma_px']['a_posteriori_rms']:9.4f} "
              f"{b['residual_rms_px']:8.4f} {b['total_rms_px']:8.4f} {s['verdict'][:60]}")
    print(f"{'the real photographs (kembla measure + adjust)':52s} {2072:5d} {'':>7s} {REAL_SIGMA0_PX:9.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
