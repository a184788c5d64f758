"""Run every benchmark and write the tables to bench/out/results.md (and stdout)."""

import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_deform  # noqa: E402
import bench_interp  # noqa: E402
import bench_pipeline  # noqa: E402
import bench_real_motion  # noqa: E402
import bench_render  # noqa: E402
import bench_stream  # noqa: E402
import bench_synth  # noqa: E402
import bench_track  # noqa: E402


def main() -> None:
    started = time.perf_counter()
    lines = [f"# lipanim benchmarks ({platform.processor() or platform.machine()}, "
             f"Python {platform.python_version()})", ""]
    lines += bench_interp.main()
    lines += [""] + bench_deform.main()
    lines += [""] + bench_render.main()
    lines += [""] + bench_synth.main()
    lines += [""] + bench_track.main()
    lines += [""] + bench_pipeline.main()
    lines += [""] + bench_real_motion.main()
    lines += [""] + bench_stream.main()
    lines += ["", f"Total benchmark time {time.perf_counter() - started:.1f} s."]
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"\nwritten to {out / 'results.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
