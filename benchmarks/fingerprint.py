"""Fingerprints of spadscan's numerical outputs, for before/after comparisons of a refactor.

Runs a fixed set of seeded commands (histograms of every architecture under each
dead-time model and with every SPAD effect on, the automotive line, the laser-off
array, a small scan frame, a short lab sweep) and prints one JSON object mapping
each case to the SHA-256 of its numbers (timings, paths and memory left out).
Two commits whose fingerprints are equal give bit-identical results on these cases:

    python benchmarks/fingerprint.py > before.json
    ... change ...
    python benchmarks/fingerprint.py > after.json
    python benchmarks/fingerprint.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# keys whose values are measurements of the machine, not results of the model
VOLATILE = {
    "elapsed_s",
    # the config echo is an input record: a key added with its default off changes no
    # number; the results below catch any change that does
    "config",
    "events_per_s",
    # spadscan spad (issue 15): its bench's own counting time, and whether the kernels
    # were compiled in this run (the machine's numba cache, not the model)
    "analysis_elapsed_s",
    "elapsed_includes_compile",
    "events_per_cpu_s",  # and its CPU time (issue 15, s20)
    "cpu_s",
    "wall_s",
    "wall_time_s",
    "peak_memory_mb",
    "memory_mb",
    "rates",
    "out_dir",
    "path",
    "config_path",
    "columns_s",
    "timing",
    "avalanches_per_s",
    "rays_per_s",
    "mrays_per_s",
    "elapsed",
    "peak_rss_mb",
    "workers",
    "threads",
}

HISTOGRAM_CASES: dict[str, list[str]] = {
    "lab_passive": [],
    "lab_nonparalyzable": ["--set", "spad.dead_time_model=nonparalyzable"],
    "lab_paralyzable": ["--set", "spad.dead_time_model=paralyzable"],
    "lab_effects": [
        "--set",
        "spad.afterpulse_prob=0.05",
        "--set",
        "spad.crosstalk_delay_s=1e-10",
        "--set",
        "spad.jitter_tail_fraction=0.2",
        "--set",
        "spad.jitter_tail_tau_s=5e-10",
        "--set",
        "ambient.irradiance_w_m2=1.96",
        "--signal-photons",
        "3",
    ],
    "lab_pulse_width": ["--set", "spad.pulse_width_s=3e-9", "--signal-photons", "10"],
    "automotive_line": ["--preset", "automotive", "--distance-m", "12", "--cycles", "300"],
}


def _strip(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in sorted(obj.items()) if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(_strip(obj), sort_keys=True).encode()).hexdigest()[:16]


def _cli(args: list[str], cwd: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "spadscan.cli", *args],
        cwd=cwd,
        check=True,
        stdout=subprocess.DEVNULL,
    )


def _exr_digest(path: Path) -> str:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = inp.read_image(format="float")
    inp.close()
    h = hashlib.sha256(" ".join(spec.channelnames).encode())
    h.update(np.ascontiguousarray(pixels).tobytes())
    return h.hexdigest()[:16]


def fingerprints() -> dict[str, str]:
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, extra in HISTOGRAM_CASES.items():
            _cli(
                [
                    "histogram",
                    "--seed",
                    "7",
                    "--cycles",
                    "2000",
                    "--rays",
                    "20000",
                    "--json",
                    str(d / f"{name}.json"),
                    *extra,
                ],
                d,
            )
            out[f"histogram/{name}"] = _digest(json.loads((d / f"{name}.json").read_text()))
        _cli(["spad", "--seed", "3", "--cycles", "2000", "--json", str(d / "spad.json")], d)
        out["spad"] = _digest(json.loads((d / "spad.json").read_text()))
        _cli(
            [
                "scan",
                "--out",
                str(d / "scan"),
                "--seed",
                "5",
                "--no-preview",
                "-q",
                "--set",
                "scan.fov_x_deg=6",
                "--set",
                "scan.cycles_per_position=50",
            ],
            d,
        )
        out["scan/frame.exr"] = _exr_digest(d / "scan" / "frame.exr")
        metrics = json.loads((d / "scan" / "metrics.json").read_text())
        out["scan/metrics"] = _digest(metrics.get("architectures", metrics))
        _cli(
            [
                "lab",
                "--out",
                str(d / "lab"),
                "--seed",
                "2",
                "--measurements",
                "4",
                "--cycles",
                "500",
                "--distances",
                "1,3",
                "--no-raster",
            ],
            d,
        )
        out["lab"] = _digest(json.loads((d / "lab" / "lab.json").read_text()).get("points"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args()
    if args.compare:
        a, b = (json.loads(Path(p).read_text()) for p in args.compare)
        diff = {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}
        print(
            json.dumps(
                {"cases": len(set(a) | set(b)), "identical": not diff, "differ": diff}, indent=2
            )
        )
        return 0 if not diff else 1
    print(json.dumps(fingerprints(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
