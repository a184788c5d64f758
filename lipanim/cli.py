"""The ``lipanim`` command line. Each command: read files, call one pure function, write files.

Errors in the user's input reach them as one line (``Error: <file>: <problem>``) with exit
code 2 and no output file. Logs go to stderr; data go to files.
"""

import functools
import logging
import time
from pathlib import Path

import click

from lipanim import __version__, interp
from lipanim.config import dump_yaml, load_config, override
from lipanim.errors import InputError, in_file
from lipanim.files import write_atomic
from lipanim.formats import Trajectory, load_keys, load_traj, traj_json

log = logging.getLogger("lipanim")


class UserError(click.ClickException):
    """Bad input: one line on stderr, exit code 2."""

    exit_code = 2


def _setup_logging(verbose: int, quiet: int) -> None:
    level = logging.INFO - 10 * verbose + 10 * quiet
    handler = logging.StreamHandler()  # stderr
    handler.setFormatter(logging.Formatter("lipanim: %(message)s"))
    root = logging.getLogger("lipanim")
    root.handlers[:] = [handler]
    root.setLevel(max(logging.DEBUG, min(level, logging.ERROR)))
    root.propagate = False


def command(group, name: str):
    """A lipanim command with --config, -v and -q; its function gets the loaded config first."""

    def decorate(f):
        @group.command(name)
        @click.option(
            "--config", "config_path", type=click.Path(dir_okay=False),
            help="YAML file overriding settings of configs/default.yaml.",
        )
        @click.option("-v", "--verbose", count=True, help="More log output (stderr).")
        @click.option("-q", "--quiet", count=True, help="Less log output (stderr).")
        @functools.wraps(f)
        def run(config_path, verbose, quiet, **kwargs):
            _setup_logging(verbose, quiet)
            try:
                return f(load_config(config_path), **kwargs)
            except InputError as e:
                raise UserError(str(e)) from None

        return run

    return decorate


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lipanim")
def cli():
    """Video of a mouth to 3D lip animation (Adachi & Tanaka's homotopy method).

    Keyframes of 16 lip markers are interpolated by a homotopy of blending and Hermite
    scaling functions; the 160-node muscle wireframe follows the markers.
    """


@command(cli, "interp")
@click.argument("keys_path", metavar="KEYS.json", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Output traj.json (SPEC §6).")
@click.option("--fps", type=float, help="Output frame rate (default: interp.fps).")
@click.option("--blend-n", type=float, help="Blending parameter n > -1 (default: interp.blend_n).")
@click.option("--mode", type=click.Choice(interp.MODES), help="Interpolation frame.")
@click.option("--velocity", type=click.Choice(("auto",) + interp.VELOCITY_SCHEMES),
              help="Key velocities: auto = given if the keys have them, else central.")
@click.option("--dense", "dense_path", type=click.Path(dir_okay=False),
              help="traj.json of dense samples, for --velocity dense.")
def interp_command(config, keys_path, out_path, fps, blend_n, mode, velocity, dense_path):
    """Interpolate keyframes (keys.json) into dense marker motion (traj.json)."""
    started = time.perf_counter()
    cfg = override(config.interp, fps=fps, blend_n=blend_n, mode=mode, velocity=velocity)
    keys = load_keys(keys_path)
    scheme = cfg.velocity
    if scheme == "auto":
        scheme = "given" if keys.velocities is not None else "central"
    if scheme == "given" and keys.velocities is None:
        raise in_file(keys_path, "has no velocities; use --velocity backward, central or dense")
    dense = None
    if scheme == "dense":
        if dense_path is None:
            raise InputError("--velocity dense needs --dense TRAJ.json with the dense samples")
        dense = load_traj(dense_path)
    velocities = interp.key_velocities(
        scheme, keys.t, keys.points, given=keys.velocities,
        dense_t=None if dense is None else dense.times,
        dense_x=None if dense is None else dense.points,
        half_window=cfg.dense_half_window, order=cfg.dense_order,
    )
    times = interp.output_times(keys.t[0], keys.t[-1], cfg.fps)
    try:
        points = interp.interpolate(
            keys.t, keys.points, velocities, times, n=cfg.blend_n, mode=cfg.mode,
            frame=keys.frame,
        )
    except ValueError as e:
        raise in_file(keys_path, str(e)) from None
    write_atomic(out_path, traj_json(Trajectory(fps=cfg.fps, times=times, points=points)))
    log.info(
        "%d keys -> %d frames at %g fps (mode %s, velocity %s, n = %g) in %.2f s -> %s",
        len(keys.t), len(times), cfg.fps, cfg.mode, scheme, cfg.blend_n,
        time.perf_counter() - started, out_path,
    )


@command(cli, "demo")
@click.option("--out", "out_dir", default="demo_out", show_default=True,
              type=click.Path(file_okay=False), help="Folder for the demo's outputs.")
def demo_command(config, out_dir):
    """Run the pipeline on the bundled sample and report each stage's error."""
    from lipanim.demo import run_demo

    started = time.perf_counter()
    lines = run_demo(Path(out_dir), config)
    click.echo("\n".join(lines))
    log.info("demo done in %.2f s -> %s", time.perf_counter() - started, out_dir)


@command(cli, "config")
@click.option("--defaults", is_flag=True, help="Print the built-in defaults, ignoring --config.")
def config_command(config, defaults):
    """Print the settings in effect (YAML, with one comment per setting) to stdout."""
    click.echo(dump_yaml() if defaults else dump_yaml(config), nl=False)


def main():
    cli(prog_name="lipanim")


if __name__ == "__main__":
    main()
