"""Command-line interface: ``pccjax <command>``.

Commands:
  model     evaluate the model of the paper's robot at a configuration and print
            tip, B, G, the steady-state wrench and its admissibility.

Errors in the input give one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def write_json_atomic(path: Path, data) -> None:
    """Writes JSON to ``path`` atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _parse_q(text: str, n: int):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--q: expected {3 * n} comma-separated numbers, got {text!r}") from None
    if len(values) != 3 * n:
        raise ValueError(f"--q: expected {3 * n} values for a {n}-segment robot, got {len(values)}")
    return values


def _cmd_model(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp
    import numpy as np

    import pccjax as p

    robot = p.paper_robot(mass_scale=args.mass_scale, length_scale=args.length_scale)
    q = jnp.asarray(_parse_q(args.q, robot.n_segments), robot.dtype)
    if not np.all(np.isfinite(np.asarray(q))):
        raise ValueError("--q: values must be finite")
    t0 = time.perf_counter()
    wrench = p.steady_state_wrench(robot, q)
    margin = p.admissible_margin(robot, wrench)
    metrics = {
        "dtype": str(np.dtype(robot.dtype)),
        "q": np.asarray(q).tolist(),
        "tip_position": np.asarray(p.tip_position(robot, q)).tolist(),
        "mass_matrix_eigenvalues": np.linalg.eigvalsh(np.asarray(p.mass_matrix(robot, q))).tolist(),
        "gravity_vector": np.asarray(p.gravity_vector(robot, q)).tolist(),
        "steady_state_wrench": np.asarray(wrench).tolist(),
        "admissible_margin": np.asarray(margin).tolist(),
        "holdable": bool(np.all(np.asarray(margin) >= 0)),
        "wall_time_s": time.perf_counter() - t0,
    }
    for key in ("tip_position", "admissible_margin", "holdable"):
        print(f"{key}: {metrics[key]}")
    out = Path(args.out) / "metrics.json"
    write_json_atomic(out, metrics)
    print(f"wrote {out} ({metrics['dtype']})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pccjax", description="PCC soft-robot model and control (JAX).")
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("model", help="evaluate the paper robot's model at a configuration")
    m.add_argument("--q", default="0.0,0.4,-0.3,0.0,0.4,-0.3,0.0,0.4,-0.3",
                   help="configuration phi,theta,dL per segment (comma-separated)")
    m.add_argument("--mass-scale", type=float, default=1.0)
    m.add_argument("--length-scale", type=float, default=1.0)
    m.add_argument("--out", default="results/model")
    m.add_argument("--float32", action="store_true")
    m.set_defaults(func=_cmd_model)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"pccjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
