"""Benchmark: detection and centring on a 24-megapixel image with 200 targets.

A synthetic 6000 x 4000 image (16-bit: 200 bright elliptical targets of 6-12 px radius
on a dark, unevenly lit background with Gaussian noise) is measured with each
estimator on one core (OpenBLAS and OpenCV limited to one thread). Prints megapixels per
second; target: at least 100 Mpx/s for detection + centring on one core.

    .venv/bin/python bench/bench_measure.py
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402


def synthetic(rng, W=6000, H=4000, n=200):
    img = 200 + 100 * np.add.outer(np.linspace(0, 1, H), np.linspace(0, 1, W))  # uneven light
    cu = rng.uniform(50, W - 50, n)
    cv = rng.uniform(50, H - 50, n)
    r = rng.uniform(6, 12, n)
    for u, v, rr in zip(cu, cv, r):  # building the test image, not measuring it
        u0, v0 = int(u) - 16, int(v) - 16
        yy, xx = np.mgrid[v0:v0 + 32, u0:u0 + 32] + 0.5
        img[v0:v0 + 32, u0:u0 + 32] += 20000 * np.clip(rr + 0.5 - np.hypot(xx - u, yy - v), 0, 1)
    img += rng.normal(0, 20, img.shape)
    return np.clip(img, 0, 65535).astype(np.uint16), np.stack([cu, cv], 1)


def main():
    import cv2
    cv2.setNumThreads(1)
    from kembla.measure.centre import measure_centres
    from kembla.measure.detect import detect
    rng = np.random.default_rng(1)
    img, truth = synthetic(rng)
    mpx = img.size / 1e6
    f = img
    t0 = time.perf_counter()
    blobs = detect(f, "bright")
    t1 = time.perf_counter()
    print(f"image {img.shape[1]} x {img.shape[0]} ({mpx:.0f} Mpx), {len(truth)} targets, one core")
    print(f"detection: {t1 - t0:.3f} s ({mpx / (t1 - t0):.0f} Mpx/s), {len(blobs.centre)} candidates")
    for est in ("centroid", "ellipse", "lsm"):
        t2 = time.perf_counter()
        c = measure_centres(f, blobs.centre, 16, est)
        t3 = time.perf_counter()
        d = np.linalg.norm(c.uv[:, None] - truth[None], axis=2).min(axis=1)
        total = (t1 - t0) + (t3 - t2)
        print(f"{est:9s}: centring {t3 - t2:.3f} s; detection + centring {mpx / total:.0f} Mpx/s "
              f"(target >= 100); median distance to the drawn centres {np.median(d):.3f} px")


if __name__ == "__main__":
    main()
