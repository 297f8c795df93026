"""Accuracy of the image pipeline against rendered truth; writes imaging_accuracy.md (and its
figures) into the folder given with --out (the shipped report: --out docs).

    python bench/imaging_accuracy.py --out docs [--frames 1000]

1. Position and orientation errors at noise 5 DN (200/90/35 DN, |psi| <= 30 degrees): navctl's
   anti-aliased silhouette versus the plain pipeline (binary-mask barycenter, intensity centroid
   of the binary mask), both on the same frames.
2. The same against the noise level.
3. |p| versus the tilt psi of the cap axis.
4. The paper's check of the read-out (its Fig. 2c): the angle between the measured p and the
   particle's displacement over 5 s, for active (v = 0.2 µm/s) and passive particles, simulated
   with navctl's physics, rendered and analysed.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from navctl.imaging import Detection, analyze  # noqa: E402
from navctl.sim_camera.physics import DiffusionParams, ParticleState, step  # noqa: E402
from navctl.sim_camera.render import Appearance, CameraModel, ParticleView, Renderer  # noqa: E402

SIZE = 64


def plain_pipeline(frame: Any) -> tuple[float, float, float, float]:
    """The paper's steps taken literally: threshold, filled outer contour, barycenter of the
    binary mask, contrast stretch, intensity centroid of the binary mask."""
    f = frame.astype(np.float32)
    background = float(np.median(f))
    mask = (f < 0.7 * background).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(mask)
    cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, -1)
    inside = filled.astype(bool)
    lo, hi = np.percentile(f[inside], (5, 95))
    stretch = np.clip((f - lo) / (hi - lo), 0, 1) * inside
    m, mi = cv2.moments(filled.astype(np.float32)), cv2.moments(stretch.astype(np.float32))
    bx, by = m["m10"] / m["m00"], m["m01"] / m["m00"]
    return bx, by, mi["m10"] / mi["m00"] - bx, mi["m01"] / mi["m00"] - by


def angle_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def errors(n: int, noise_dn: float, seed: int, psi_max_deg: float = 30.0) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    read = math.sqrt(max(noise_dn**2 - 200 / 12.5, 0.0)) if noise_dn >= 4 else noise_dn
    look = Appearance(read_noise_dn=read, electrons_per_dn=12.5 if noise_dn >= 4 else 0.0)
    renderer = Renderer(CameraModel(SIZE, SIZE), look, rng)
    out: dict[str, list[float]] = {k: [] for k in ("pos", "orient", "p", "pos_plain",
                                                    "orient_plain", "p_plain")}
    for _ in range(n):
        view = ParticleView(SIZE / 2 + rng.uniform(-0.5, 0.5), SIZE / 2 + rng.uniform(-0.5, 0.5),
                            rng.uniform(-math.pi, math.pi),
                            math.radians(rng.uniform(-psi_max_deg, psi_max_deg)))
        frame = renderer.render([view])
        d = analyze(frame)
        out["pos"].append(math.hypot(d.x_px - view.x_px, d.y_px - view.y_px))
        out["orient"].append(angle_deg(math.atan2(d.py_px, d.px_px), view.phi_rad))
        out["p"].append(d.p_len_px)
        bx, by, px, py = plain_pipeline(frame)
        out["pos_plain"].append(math.hypot(bx - view.x_px, by - view.y_px))
        out["orient_plain"].append(angle_deg(math.atan2(py, px), view.phi_rad))
        out["p_plain"].append(math.hypot(px, py))
    return {k: np.array(v) for k, v in out.items()} | {"noise": look.background_noise_dn}


def p_versus_tilt(seed: int) -> tuple[list[int], list[float], list[float]]:
    rng = np.random.default_rng(seed)
    renderer = Renderer(CameraModel(SIZE, SIZE), rng=rng)
    tilts = list(range(0, 91, 5))
    mean, std = [], []
    for tilt in tilts:
        lengths = [analyze(renderer.render([ParticleView(
            32 + rng.uniform(-0.5, 0.5), 32 + rng.uniform(-0.5, 0.5),
            rng.uniform(-math.pi, math.pi), math.radians(tilt))])).p_len_px for _ in range(60)]
        mean.append(float(np.mean(lengths)))
        std.append(float(np.std(lengths)))
    return tilts, mean, std


def p_versus_motion(seed: int, particles: int = 150, frames: int = 40, lag: int = 10
                    ) -> dict[str, np.ndarray]:
    """Angle between measured p and the displacement over ``lag`` frames (0.5 s each)."""
    out = {}
    for label, speed in (("active", 0.2), ("passive", 0.0)):
        rng = np.random.default_rng(seed)
        renderer = Renderer(CameraModel(160, 160), rng=rng)
        state = ParticleState.create(np.zeros((particles, 2)), rng.uniform(-math.pi, math.pi,
                                     particles), rng.uniform(-0.3, 0.3, particles))
        track: list[list[Detection]] = [[] for _ in range(particles)]
        for _ in range(frames):
            for i in range(particles):
                x, y = state.r_um[i] / 0.305 + 80
                track[i].append(analyze(renderer.render([ParticleView(
                    x, y, state.phi_rad[i], state.psi_rad[i])])))
            step(state, speed, 0.5, DiffusionParams(), rng)
        angles = []
        for dets in track:
            for k in range(0, frames - lag, lag):
                a, b = dets[k], dets[k + lag]
                if a.found and b.found and a.p_len_px > 0.3:
                    move = math.atan2(b.y_px - a.y_px, b.x_px - a.x_px)
                    angles.append(math.degrees(
                        (move - math.atan2(a.py_px, a.px_px) + math.pi) % (2 * math.pi) - math.pi))
        out[label] = np.array(angles)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--out", type=Path, required=True,
                        help="the folder to write the report into (docs: the shipped one)")
    args = parser.parse_args()
    figures = args.out / "figures"
    figures.mkdir(parents=True, exist_ok=True)

    main_run = errors(args.frames, 5.0, seed=1)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, unit in ((axes[0], "pos", "px"), (axes[1], "orient", "°")):
        hi = np.percentile(np.concatenate([main_run[key], main_run[key + "_plain"]]), 99)
        bins = np.linspace(0, hi, 40)
        ax.hist(main_run[key + "_plain"], bins, alpha=0.6, label="plain (binary mask)")
        ax.hist(main_run[key], bins, alpha=0.6, label="navctl (anti-aliased)")
        ax.set_xlabel(f"{'position' if key == 'pos' else 'orientation'} error ({unit})")
        ax.legend(fontsize=8)
    fig.suptitle(f"{args.frames} rendered frames, noise 5 DN, |psi| <= 30°")
    fig.tight_layout()
    fig.savefig(figures / "imaging_errors.png", dpi=110)
    plt.close(fig)

    noise_rows = []
    for noise in (2.0, 5.0, 10.0, 20.0):
        run = main_run if noise == 5.0 else errors(args.frames // 2, noise, seed=2)
        noise_rows.append((noise, run))

    tilts, p_mean, p_std = p_versus_tilt(seed=3)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.errorbar(tilts, p_mean, yerr=p_std, fmt="-o", ms=3, capsize=2, label="measured |p|")
    ax.plot(tilts, [p_mean[0] * math.cos(math.radians(t)) for t in tilts], "--",
            label="|p|(0°) cos psi")
    ax.set_xlabel("tilt psi of the cap axis (°)")
    ax.set_ylabel("|p| (px)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(figures / "imaging_p_vs_tilt.png", dpi=110)
    plt.close(fig)

    motion = p_versus_motion(seed=4)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    bins = np.linspace(-180, 180, 25)
    ax.hist(motion["passive"], bins, density=True, alpha=0.6, label="passive (v = 0)")
    ax.hist(motion["active"], bins, density=True, alpha=0.6, label="active (v = 0.2 µm/s)")
    ax.set_xlabel("angle between p and the displacement over 5 s (°)")
    ax.set_ylabel("probability density")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / "imaging_p_vs_motion.png", dpi=110)
    plt.close(fig)

    def med(a: np.ndarray) -> str:
        return f"{np.median(a):.3f}"

    lines = [
        "# Image pipeline accuracy against rendered truth",
        "",
        f"Generated by `python bench/imaging_accuracy.py --out docs --frames {args.frames}`; "
        "do not edit. "
        "Frames from `navctl.sim_camera.render` (64 x 64 px crops of the 1280 x 1024 camera, "
        "0.305 µm/px, a 13.8 px particle, PSF sigma 1 px, 200/90/35 DN, read and shot noise), "
        "particle centres uniform within a pixel, azimuth uniform, tilt |psi| <= 30°.",
        "",
        "## Position and orientation at noise 5 DN",
        "",
        "| pipeline | position error median (px) | p95 | orientation error median (°) | p95 "
        "| mean \\|p\\| (px) |",
        "|---|---|---|---|---|---|",
        f"| navctl (anti-aliased silhouette) | {med(main_run['pos'])} | "
        f"{np.percentile(main_run['pos'], 95):.3f} | {np.median(main_run['orient']):.2f} | "
        f"{np.percentile(main_run['orient'], 95):.1f} | {np.mean(main_run['p']):.2f} |",
        f"| plain (binary-mask barycenter and centroid) | {med(main_run['pos_plain'])} | "
        f"{np.percentile(main_run['pos_plain'], 95):.3f} | "
        f"{np.median(main_run['orient_plain']):.2f} | "
        f"{np.percentile(main_run['orient_plain'], 95):.1f} | "
        f"{np.mean(main_run['p_plain']):.2f} |",
        "",
        "Goals: position median <= 0.25 px, orientation median <= 3°. The plain pipeline's "
        "barycenter moves in whole-pixel steps of the mask, and the cap side of the mask reaches "
        "further out than the crescent side (it is darker), which biases it towards the cap by "
        "about 0.3 px; its intensity centroid also mixes background into the rim pixels, which "
        "shortens |p| and makes the direction noisier. (With a |p| of about 0.4 px a plain "
        "pipeline's orientation error is about 6°; on these frames its |p| is larger, see the "
        "table, so its pixelisation error is a smaller part of it.)",
        "",
        "![error distributions](figures/imaging_errors.png)",
        "",
        "## Against the noise level",
        "",
        "| noise sigma (DN) | position median (px) | orientation median (°) | plain: orientation "
        "median (°) |",
        "|---|---|---|---|",
    ]
    for _, run in noise_rows:
        lines.append(f"| {run['noise']:.0f} | {med(run['pos'])} | {np.median(run['orient']):.2f}"
                     f" | {np.median(run['orient_plain']):.2f} |")
    lines += [
        "",
        "## |p| versus the tilt of the cap axis",
        "",
        "|p| is largest with the cap axis in the image plane and falls towards 0 as the cap turns "
        "up or down (mean ± std of 60 frames per tilt). It falls faster than cos psi beyond about "
        "45°: at a steep tilt the remaining asymmetry sits in the blurred rim, which the "
        "intensity centroid deliberately leaves out (rim pixels mix with the background). Near "
        "90° the measured |p| is the noise floor. The strategies use only p's direction; the "
        "orientation calibration (`loop.in_plane_p_px`) scales |p| by its in-plane value.",
        "",
        "![|p| versus psi](figures/imaging_p_vs_tilt.png)",
        "",
        "## p against the direction of motion (the paper's validation)",
        "",
        "150 simulated particles (navctl's physics, D_T = 0.027 µm²/s, D_R = 1/120 s⁻¹), 40 "
        "frames 0.5 s apart, rendered and analysed; the angle between p at a frame and the "
        "displacement over the next 5 s. Active particles move along p, so the distribution "
        f"peaks at 0 (median |angle| {np.median(np.abs(motion['active'])):.0f}°, "
        f"{len(motion['active'])} pairs); passive ones move at random "
        f"(median |angle| {np.median(np.abs(motion['passive'])):.0f}°, flat; 90° for a "
        "uniform distribution).",
        "",
        "![p versus motion](figures/imaging_p_vs_motion.png)",
        "",
    ]
    (args.out / "imaging_accuracy.md").write_text("\n".join(lines))
    print(f"wrote {args.out / 'imaging_accuracy.md'}")
    print("\n".join(lines[8:12]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
