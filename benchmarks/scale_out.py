"""Large matrices: how soon a second run starts solving, and pairs/s on several devices.

    python benchmarks/scale_out.py ../shared/data/tari1000 [--shapes 200] [--every 5] [--device-shapes 16]

1. **Start-up** (fresh processes): a folder of ``--shapes`` links to every ``--every``-th image
   is given to ``gmds-jax matrix`` twice with a new, empty ``--cache`` and a new, empty mesh
   cache (``GMDS_JAX_MESH_CACHE``); the time from starting the process to its first solved
   chunk (the progress bar's first update) is measured for the first run (reading, meshing,
   geodesics, sampling; compiled programs as the machine's compilation cache has them) and for
   the second (everything read back from the prepared-shape cache).  The ratio is the
   speed-up of the cache; the issue's target is the second run solving within 5 s for 200
   shapes.
2. **Devices**: ``pairwise_distances`` over ``--device-shapes`` shapes in one fresh process
   with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``: pairs/s on 1 device (2 threads,
   the default) and split over the 2 host devices (1 thread), the same matrix bit for bit.  On a
   CPU the two "devices" share the cores, so this checks the path, not a speed-up.

The peer here is gmds_jax's own one-process, one-device, in-memory path (no other library
streams GH matrices).  Medians over ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time


def _links(folder: str, shapes: int, every: int, into: str) -> None:
    import gmds_jax as gj

    for path in gj.datasets.image_paths(folder)[::every][:shapes]:
        os.symlink(os.path.abspath(path), os.path.join(into, os.path.basename(path)))


def seconds_to_first_chunk(folder: str, cache: str, out: str, env: dict) -> float:
    """Seconds from starting ``gmds-jax matrix`` until it reports solved pairs (then it is
    stopped)."""
    argv = [
        sys.executable,
        "-u",
        "-m",
        "gmds_jax",
        "matrix",
        folder,
        "--out",
        out,
        "--cache",
        cache,
        "--no-resume",
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, bufsize=1, env=env
    )
    buffer = ""
    try:
        while True:
            char = proc.stderr.read(1)
            if not char:
                raise RuntimeError(f"gmds-jax matrix ended before solving: {buffer[-2000:]}")
            buffer += char
            tail = buffer[-200:]
            if "pairwise gh:" in tail and any(f"| {k}/" in tail for k in range(1, 100)):
                return time.perf_counter() - t0
    finally:
        proc.kill()
        proc.wait()


DEVICES = textwrap.dedent(
    """
    import sys, time, numpy as np, jax, gmds_jax as gj
    paths = gj.datasets.image_paths(sys.argv[1])[:: int(sys.argv[2])][: int(sys.argv[3])]
    shapes = gj.PreparedShapes(paths, cache=sys.argv[4])
    runs = {"1 device, 2 threads": dict(devices=1, threads=2), "2 devices, 1 thread": dict(threads=1)}
    result = {}
    for name, kw in runs.items():
        gj.pairwise_distances(shapes[:4], progress=False, **kw)  # compile
        times = []
        for _ in range(int(sys.argv[5])):
            t0 = time.perf_counter(); D = gj.pairwise_distances(shapes, progress=False, **kw); times.append(time.perf_counter() - t0)
        result[name] = (D, sorted(times)[len(times) // 2])
    (a, ta), (b, tb) = result.values()
    n = len(paths) * (len(paths) - 1) // 2
    print(f"devices: {len(jax.local_devices())}; {n} pairs; same matrix bit for bit: {np.array_equal(a, b)}")
    for name, (_, t) in result.items():
        print(f"| {name} | {t:.1f} s | {n / t:.1f} pairs/s |")
    print(f"ratio (2 devices / 1 device, pairs/s): {ta / tb:.2f}")
    """
)


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("folder")
    ap.add_argument("--shapes", type=int, default=200)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--device-shapes", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-devices", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder, cache = os.path.join(tmp, "shapes"), os.path.join(tmp, "cache")
        os.makedirs(folder)
        _links(args.folder, args.shapes, args.every, folder)
        out = os.path.join(tmp, "D.npy")
        # a fresh mesh cache too, or the first run would read back meshes of earlier runs
        env = dict(os.environ, GMDS_JAX_MESH_CACHE=os.path.join(tmp, "meshes"))
        first = seconds_to_first_chunk(folder, cache, out, env)
        again = [seconds_to_first_chunk(folder, cache, out, env) for _ in range(args.repeats)]
        second = statistics.median(again)
        print(
            f"start-up, {args.shapes} shapes (every {args.every}th of {args.folder}), seconds to the first solved chunk:"
        )
        print(f"| first run (empty shape and mesh caches) | {first:.1f} s |")
        print(
            f"| second run (cache warm), median of {args.repeats} | {second:.1f} s |"
            f" ({', '.join(f'{t:.1f}' for t in again)})"
        )
        print(f"ratio first / second: {first / second:.1f}")
        if not args.no_devices:
            env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
            argv = [
                sys.executable,
                "-c",
                DEVICES,
                args.folder,
                str(args.every),
                str(args.device_shapes),
                cache,
                str(args.repeats),
            ]
            print(
                subprocess.run(argv, env=env, capture_output=True, text=True, check=True).stdout,
                end="",
            )


if __name__ == "__main__":
    main()
