"""The ``fieldray`` command line: ``render``, ``info``, ``convert``, ``demo``,
``presets``, ``nebula``, ``precompute-ambient``, ``poisson``, ``rrte``, ``flow``.

Each subcommand parses its options and calls the API (figure building,
checkpoints and file writing live there: :mod:`fieldray.demo`,
:func:`fieldray.nebula.reconstruct_nebula`, :func:`fieldray.flow.animate` …);
options that several subcommands share are defined once, by the ``_add_*``
helpers below."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings

import numpy as np

from . import datasets
from ._checks import size2
from .camera import VIEWS, anatomical_axes
from .resources import check_memory
from .volume import Volume


def _int(lo: int = 1):
    """An argparse type: an integer >= ``lo`` (argparse names the option)."""
    def parse(spec: str) -> int:
        try:
            v = int(spec)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {spec!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        return v
    return parse


def _float(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False):
    """An argparse type: a finite number in ``[lo, hi]`` (open ends with
    ``lo_open`` / ``hi_open``); the same ranges the API checks, refused before
    any input is read."""
    def parse(spec: str) -> float:
        try:
            v = float(spec)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {spec!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {spec!r}")
        if (lo is not None and (v < lo or lo_open and v == lo)) or \
                (hi is not None and (v > hi or hi_open and v == hi)):
            left = "any" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
            right = "any" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
            if lo is not None and hi is None:
                want = f"a number {'>' if lo_open else '>='} {lo:g}"
            elif hi is not None and lo is None:
                want = f"a number {'<' if hi_open else '<='} {hi:g}"
            else:
                want = f"a number in {left}, {right}"
            raise argparse.ArgumentTypeError(f"expected {want}, got {spec}")
        return v
    return parse


def _dataset_spec(spec: str):
    """``(name, kwargs)`` of ``dataset:NAME[:N]``, or None for a file."""
    if not spec.startswith("dataset:"):
        return None
    parts = spec.split(":")
    name = parts[1]
    if name not in datasets.BUILTIN:
        raise ValueError(f"INPUT: unknown dataset {name!r}; expected one of "
                         f"{', '.join(datasets.BUILTIN)}")
    if len(parts) > 2 and not parts[2].isdigit():
        raise ValueError(f"INPUT: expected dataset:NAME[:N] with an integer N, got {spec!r}")
    return name, ({"n": int(parts[2])} if len(parts) > 2 else {})


def _dataset(spec: str, table: dict, name: str, kw: dict):
    """``table[name](**kw)`` with its errors named after INPUT."""
    try:
        return table[name](**kw)
    except ValueError as e:
        raise type(e)(f"INPUT {spec!r}: {str(e).removeprefix('n: ')}") from None


def _input_hints(spec: str, args) -> dict:
    """The load hints of the raw-input options (--shape, --spacing, ...)."""
    hints = {}
    try:
        if getattr(args, "shape", None):
            hints["shape"] = tuple(int(v) for v in args.shape.lower().split("x"))[::-1]
        if getattr(args, "spacing", None):
            hints["spacing"] = tuple(float(v) for v in args.spacing.split(","))
    except ValueError:
        raise ValueError("--shape: expected NXxNYxNZ, --spacing: expected SX,SY,SZ") from None
    if getattr(args, "dtype", None):
        hints["dtype"] = args.dtype
    if getattr(args, "big_endian", False):
        hints["byteorder"] = "big"
    if spec.lower().endswith(_IMAGE_EXTENSIONS):
        raise ValueError(f"INPUT {spec!r}: a 2-D image; {_needs_volume(args)}")
    return hints


def _input_error(spec: str, e: Exception, args) -> Exception:
    """``e`` from reading INPUT, renamed: load names its own argument
    ('path') or the file; here that is INPUT."""
    msg = str(e)
    for prefix in ("path: ", f"{spec}: ", "array: ", "source: "):
        msg = msg.removeprefix(prefix)
    if "3-D" in msg:
        msg += f"; {_needs_volume(args)}"
    try:
        return type(e)(f"INPUT {spec!r}: {msg}")
    except TypeError:  # an exception type that takes other arguments
        return ValueError(f"INPUT {spec!r}: {msg}")


def _open_input(spec: str, args) -> Volume:
    """A file path, or ``dataset:NAME[:N]`` for a built-in field."""
    from .io import load

    ds = _dataset_spec(spec)
    if ds is not None:
        return _dataset(spec, datasets.BUILTIN, *ds)
    hints = _input_hints(spec, args)
    try:
        return load(spec, **hints)
    except (ValueError, OSError) as e:
        raise _input_error(spec, e, args) from None


#: Picture formats: 2-D, never a volume (the input of ``fieldray nebula``).
_IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".gif", ".bmp", ".webp")


def _needs_volume(args) -> str:
    from .io import _EXTENSIONS

    return (f"fieldray {getattr(args, 'command', 'render')} expects a 3-D volume "
            f"({' '.join(_EXTENSIONS)}); to reconstruct one from a single 2-D image use "
            f"'fieldray nebula'")


def _add_input(p: argparse.ArgumentParser, optional: bool = False) -> None:
    from .io import _EXTENSIONS  # the formats fieldray.load reads: one list, no drift

    p.add_argument("input", metavar="INPUT", nargs="?" if optional else None,
                   help="volume file (" + " ".join(_EXTENSIONS) + ") or "
                        "dataset:NAME[:N] (" + ", ".join(datasets.BUILTIN) + ")")
    g = p.add_argument_group("hints for files without a header (.raw, .npy)")
    g.add_argument("--shape", help="NXxNYxNZ samples (raw)")
    g.add_argument("--dtype", help="element type, e.g. uint8, uint16, float32 (raw)")
    g.add_argument("--spacing", help="SX,SY,SZ voxel size in world units")
    g.add_argument("--big-endian", action="store_true", help="raw data is big-endian")


def parse_light(spec: str, vol: Volume):
    """``point:X,Y,Z[:I]``, ``point:center[:I]`` or ``dir:DX,DY,DZ[:I]``; I is
    an intensity or R,G,B (world units; ``dir`` is where the light travels)."""
    from .render import DirectionalLight, PointLight

    parts = spec.split(":")
    kind = parts[0].lower()
    if kind not in ("point", "dir", "directional") or len(parts) not in (2, 3):
        raise ValueError(f"--light: expected point:X,Y,Z[:I], point:center[:I] or "
                         f"dir:DX,DY,DZ[:I], got {spec!r}")
    try:
        if kind == "point" and parts[1].lower() == "center":
            v = vol.center
        else:
            v = tuple(float(x) for x in parts[1].split(","))
        color = 1.0
        if len(parts) == 3:
            c = tuple(float(x) for x in parts[2].split(","))
            color = c[0] if len(c) == 1 else c
    except ValueError:
        raise ValueError(f"--light: expected numbers in {spec!r}") from None
    if len(v) != 3:
        raise ValueError(f"--light: expected three coordinates in {spec!r}")
    return PointLight(v, color) if kind == "point" else DirectionalLight(v, color)


# -- options shared by several subcommands ---------------------------------------------

def _add_output(p, help: str, default: str | None = None, required: bool | None = None) -> None:
    p.add_argument("-o", "--output", required=default is None if required is None else required,
                   default=default, help=help)


def _add_quiet(p) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")


def _add_threads(p) -> None:
    p.add_argument("--threads", type=_int(1), default=None,
                   help="worker threads [FIELDRAY_THREADS or all cores]")


def _add_sort_first(p, description: str, one_process: str) -> None:
    """The options of sort-first rendering under mpiexec (render, view)."""
    sf = p.add_argument_group("parallel rendering (thesis ch. 6)", description)
    sf.add_argument("--memory-budget", metavar="SIZE", default=None,
                    help="bricks each rank may hold, e.g. 2GiB or 800MB: each rank then loads "
                    "only the bricks its part of the image needs [none: every rank holds every "
                    "visible brick]; also " + one_process)
    sf.add_argument("--cache", choices=("proximity", "lru"), default="proximity",
                    help="brick cache: pre-load the bricks nearest the view, or load on "
                    "demand and evict the least recently used [proximity]")
    sf.add_argument("--balance", choices=("cost", "performance"), default="cost",
                    help="split the image by each pixel's estimated cost, or by the ranks' "
                    "times in the last frame [cost]")
    sf.add_argument("--brick", type=_int(2), default=64,
                    help="brick size in voxels for inputs that are not bricked already [64]")
    sf.add_argument("--shadows", choices=("auto", "hybrid", "replicate"), default="auto",
                    help="the shadow model over ranks: split the light's image (hybrid "
                    "partitioning: each rank holds its piece of the light's frustum; early "
                    "termination off), or hold every visible brick on every rank (the "
                    "one-process image exactly); auto: hybrid when the visible bricks exceed "
                    "--memory-budget [auto]")


def _add_seed(p, what: str = "random") -> None:
    p.add_argument("--seed", type=_int(0), default=0, help=f"{what} seed [0]")


def _add_size(p, default: str = "512x512", what: str = "image") -> None:
    p.add_argument("--size", default=default, help=f"{what} WIDTHxHEIGHT [{default}]")


def _add_fps(p, default: float, what: str = "animation") -> None:
    p.add_argument("--fps", type=_float(0.0, lo_open=True), default=default,
                   help=f"{what} frame rate [{default:g}]")


def _add_camera(p) -> None:
    g = p.add_argument_group("camera (an orbit about the volume's centre)")
    g.add_argument("--azimuth", type=_float(), default=30.0, help="degrees about +z [30]")
    g.add_argument("--elevation", type=_float(-90.0, 90.0), default=20.0,
                   help="degrees above x-y [20]")
    g.add_argument("--view", choices=tuple(VIEWS),
                   help="a medical view instead of the orbit, in radiological conventions "
                   "(inferior: axial from the feet, anterior up; anterior: coronal from the "
                   "front; left/right: sagittal); the anatomical axes come from the file "
                   "(RAS for NIfTI, the NRRD's space; RAS otherwise, see 'fieldray info')")
    g.add_argument("--zoom", type=_float(0.0, lo_open=True), default=1.0,
                   help=">1 moves closer [1]")
    g.add_argument("--fov", type=_float(0.0, 179.9, lo_open=True), default=30.0,
                   help="vertical field of view [30]")
    g.add_argument("--orthographic", action="store_true", help="parallel projection")


def _render_background(spec: str):
    """A colour name or #rrggbb for the renderer, or 'transparent' (alpha 0)."""
    return (0.0, 0.0, 0.0, 0.0) if spec.lower() == "transparent" else spec


def _add_sampling(p) -> None:
    g = p.add_argument_group("sampling and classification")
    g.add_argument("--range", type=_value_window, default="robust", metavar="robust|full|LO:HI",
                   help="the values a preset's 0..1 spans: robust (0.1th to 99.9th "
                   "percentile, so a few outlying voxels do not darken the picture), full (min "
                   "to max) or LO:HI in data units [robust]")
    g.add_argument("--tf", default="bands", help="preset name (see 'fieldray presets') or a "
                   "transfer-function JSON file [bands]")
    g.add_argument("--step", type=_float(1e-3), default=0.5, help="sample distance in voxels [0.5]")
    g.add_argument("--early-termination", type=_float(0.0, lo_open=True), default=None,
                   metavar="OPACITY", help="stop a ray once its opacity reaches this; 1 or "
                   "more: never [0.98; 1 under --shadows hybrid]")
    g.add_argument("--shading", action="store_true", help="gradient Blinn-Phong shading")
    g.add_argument("--preintegrated", action="store_true", help="pre-integrated classification")
    g.add_argument("--jitter", action="store_true", help="jitter ray starts (no wood grain)")
    g.add_argument("--background", type=_render_background, default="black",
                   help="colour name or #rrggbb [black]; 'transparent' for alpha")
    g.add_argument("--exposure", type=_float(0.0, lo_open=True), default=1.0,
                   help="scale the volume's light, not its opacity or the background "
                   "(2: one stop brighter) [1]")
    g.add_argument("--tone", choices=("auto", "clip", "reinhard", "filmic"), default="auto",
                   help="tone curve for 8-bit output: clip at white, or roll highlights off "
                   "(reinhard, filmic) [auto: filmic for the scattering models shadow and "
                   "ambient, whose scattered light adds up past white on dense data; clip "
                   "otherwise, which keeps a transfer function's colours exact]")


def _tone(args) -> str:
    """--tone auto: see its help (measured in benchmarks/exposure.py)."""
    if args.tone != "auto":
        return args.tone
    return "filmic" if args.model in ("shadow", "ambient") else "clip"


def _value_window(spec: str):
    s = spec.strip().lower()
    if s in ("robust", "full"):
        return s
    try:
        lo, hi = (float(v) for v in s.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected robust, full or LO:HI, got {spec!r}") \
            from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise argparse.ArgumentTypeError(f"expected finite LO < HI, got {spec!r}")
    return (lo, hi)


def _bar(args, **kw):
    """Progress on stderr (:func:`fieldray.progress.bar`): off with -q."""
    from .progress import bar

    return bar(quiet=getattr(args, "quiet", False), **kw)


def cmd_render(args) -> int:
    from .image import save_animation, save_image
    from .render import Renderer
    from .transfer import TransferFunction

    _check_render_output(args.output, args.frames)
    if args.view and args.frames > 1:
        raise ValueError("--view: gives one still view; drop --frames (or orbit with "
                         "--azimuth/--elevation)")
    w, h = size2(args.size, "--size")
    # All frames are kept for the GIF, then 8-bit copies are made.
    check_memory(float(w) * h * (16 * args.frames + 24), "--size",
                 f"{args.frames} frame(s) of {w}x{h} pixels")
    from .nebula import load_model

    rgb = load_model(args.input) if not args.input.startswith("dataset:") else None
    if rgb is not None:
        return _render_emission(args, rgb, w, h)
    vol = _open_input(args.input, args)
    tf = TransferFunction.coerce(args.tf)
    if tf.normalized:
        tf = tf.with_window(args.range)  # a copy: intervals are added in its own units
    if args.iso or args.interval:
        for spec in args.iso or []:
            v, *rest = _interval_spec(spec, "--iso", 1)
            _check_in_range(v, v, vol, tf, "--iso")
            tf.add_isosurface(v, *rest)
        for spec in args.interval or []:
            lo, hi, *rest = _interval_spec(spec, "--interval", 2)
            _check_in_range(lo, hi, vol, tf, "--interval")
            tf.add_interval(lo, hi, *rest)
        if args.model in ("auto", "ea"):
            args.model = "interval"
    lights = [parse_light(s, vol) for s in args.light or []]
    options = dict(step=args.step, shading=args.shading, preintegrated=args.preintegrated,
                   jitter=args.jitter, background=args.background, model=args.model,
                   lights=lights, g=args.g, radius=args.radius, albedo=args.albedo,
                   emission=args.emission, ao_fill=args.ao_fill,
                   reconstruction=args.reconstruction, exposure=args.exposure)
    if args.early_termination is not None:
        options["early_termination"] = args.early_termination
    from .sortfirst.render import launched_ranks

    if launched_ranks() > 1 or args.memory_budget is not None:
        if args.device == "gpu":
            raise ValueError("--device: parallel rendering (mpiexec, --memory-budget) runs on "
                             "the CPU; expected cpu or auto there")
        return _render_sort_first(args, vol, tf, options, w, h)
    r = Renderer(vol, tf, threads=args.threads, device=args.device, **options)
    cam = _orbit_camera(args, vol)

    t0 = time.perf_counter()
    model = ("interval" if tf.intervals else "ea") if args.model == "auto" else args.model
    seconds = _render_seconds(vol, w, h, args, model) * args.frames
    if seconds > 20:
        from .progress import duration, note

        note(f"fieldray render: a long render, up to about {duration(seconds)} here (--size, "
             f"--step and --model set the work)", args.quiet)
    if args.frames > 1:
        with _bar(args, total=args.frames, desc="rendering", unit="frame") as bar:
            frames = []
            for i in range(args.frames):
                frames.append(r.render(cam(args.azimuth + 360.0 * i / args.frames), (w, h)))
                bar.update()
        save_animation(frames, args.output, fps=args.fps, tone=_tone(args))
    elif seconds > 5:
        # In bands of rows (each exactly that crop of the image), to show progress.
        img = np.empty((h, w, 4), np.float32)
        band = 64
        with _bar(args, total=h, desc="rendering", unit="row") as bar:
            for y0 in range(0, h, band):
                y1 = min(y0 + band, h)
                img[y0:y1] = r.render(cam(args.azimuth), (w, h), region=(0, y0, w, y1))
                bar.update(y1 - y0)
        save_image(img, args.output, tone=_tone(args))
    else:
        save_image(r.render(cam(args.azimuth), (w, h)), args.output, tone=_tone(args))
    if not args.quiet:
        print(f"wrote {args.output} ({w}x{h}, {max(args.frames, 1)} frame(s), "
              f"{time.perf_counter() - t0:.2f} s)")
    return 0


def _orbit_camera(args, vol):
    """The camera of the orbit's frame at azimuth ``az`` (or ``--view``)."""
    from .camera import Camera

    def cam(az):
        if args.view:
            return Camera.view(vol, args.view, zoom=args.zoom, fov=args.fov,
                               orthographic=args.orthographic)
        return Camera.orbit(vol, azimuth=az, elevation=args.elevation, zoom=args.zoom,
                            fov=args.fov, orthographic=args.orthographic)
    return cam


def _render_sort_first(args, vol, tf, options, w: int, h: int) -> int:
    """``render`` under mpiexec (or with --memory-budget): sort-first over
    the ranks (thesis ch. 6), the same image as one process; rank 0 writes."""
    from .image import save_animation, save_image
    from .progress import bar as progress_bar
    from .progress import note
    from .sortfirst import SortFirst, world_comm

    comm = world_comm()
    rank = comm.Get_rank()
    quiet = args.quiet or rank != 0
    if vol.bricks is None:
        note(f"fieldray render: {args.input} is not bricked, so every rank reads all of it; "
             f"'fieldray convert {args.input} OUT.zarr' once makes each rank read only the "
             f"bricks its part of the image needs", quiet)
    sf = SortFirst(vol, tf, comm=comm, memory_budget=args.memory_budget, cache=args.cache,
                   balance=args.balance, brick=args.brick, threads=args.threads,
                   shadows=args.shadows, **options)
    cam = _orbit_camera(args, vol)
    t0 = time.perf_counter()
    frames = []
    with progress_bar(quiet=quiet, total=args.frames, desc="rendering", unit="frame") as bar:
        for i in range(args.frames):
            frames.append(sf.render(cam(args.azimuth + 360.0 * i / args.frames), (w, h)))
            bar.update()
    if rank == 0:
        if args.frames > 1:
            save_animation(frames, args.output, fps=args.fps, tone=_tone(args))
        else:
            save_image(frames[0], args.output, tone=_tone(args))
    if not quiet:
        last = sf.last
        print(f"wrote {args.output} ({w}x{h}, {max(args.frames, 1)} frame(s), "
              f"{time.perf_counter() - t0:.2f} s, {comm.Get_size()} rank(s); last frame: "
              f"{max(last.resident_bytes) / 2**20:.1f} MiB of bricks on the fullest rank, "
              f"{sum(last.reads)} brick read(s))")
    return 0


def _render_emission(args, model, w: int, h: int) -> int:
    """An RGB model (``fieldray nebula`` of a colour image) as the emission
    volume it is: exact line integrals per channel along the orbit's view
    (parallel rays), scaled so that the 99.9th percentile of the first
    frame's pixels is white at --exposure 1."""
    from .camera import Camera
    from .image import save_animation, save_image
    from .nebula import emission_image

    if args.model not in ("auto", "ea") or args.iso or args.interval or args.view:
        raise ValueError("INPUT: an RGB model [z, y, x, 3] renders as an emission volume "
                         "(exact line integrals per channel): --model, --iso, --interval and "
                         "--view do not apply")
    vol = Volume(model[..., 0])  # its geometry, for the orbit's directions

    def frame(az):
        cam = Camera.orbit(vol, azimuth=az, elevation=args.elevation)
        d = np.subtract(cam.target, cam.eye)
        return emission_image(model, d, cam.up, (w, h), args.zoom)

    t0 = time.perf_counter()
    frames, scale = [], None
    with _bar(args, total=args.frames, desc="rendering", unit="frame") as bar:
        for i in range(args.frames):
            img = frame(args.azimuth + 360.0 * i / args.frames)
            if scale is None:
                scale = args.exposure / max(float(np.percentile(img, 99.9)), 1e-30)
            rgba = np.concatenate([img * scale, np.ones_like(img[..., :1])], -1)
            frames.append(rgba.astype(np.float32))
            bar.update()
    if args.frames > 1:
        save_animation(frames, args.output, fps=args.fps, tone=_tone(args))
    else:
        save_image(frames[0], args.output, tone=_tone(args))
    if not args.quiet:
        print(f"wrote {args.output} ({w}x{h}, {args.frames} frame(s) of the emission model, "
              f"{time.perf_counter() - t0:.2f} s)")
    return 0


#: Rough core-nanoseconds per sample, per model (this 2-core AVX2 machine's
#: benchmarks), for the up-front estimate of a render's time only.
_NS_PER_SAMPLE = {"ea": 3.0, "interval": 30.0, "shadow": 12.0, "ao": 25.0, "ambient": 25.0}


def _render_seconds(vol: Volume, w: int, h: int, args, model: str) -> float:
    """An upper estimate of one frame's time: every ray through the whole
    diagonal (empty space skipping and early termination only make it less)."""
    samples = float(w) * h * float(np.linalg.norm(vol.shape)) / args.step
    threads = args.threads or os.cpu_count() or 1
    ns = _NS_PER_SAMPLE[model] * (1.5 if args.shading else 1.0)
    return samples * ns * 1e-9 / threads


def _check_in_range(lo: float, hi: float, vol: Volume, tf, flag: str) -> None:
    """An error, not a warning, for an isosurface (lo = hi) or interval that
    lies wholly outside the volume's values: no ray ever crosses it, so it
    adds nothing to the image and is always a mistake (most often data units
    given with a normalized preset, whose axis is 0..1 over the data range).
    An interval that overlaps the range only in part is legitimate ("all
    above 0.8": 0.8:2) and passes."""
    dlo, dhi = tf.window_of(vol)
    vlo, vhi = (0.0, 1.0 if dhi > dlo else 0.0) if tf.normalized else (dlo, dhi)
    overlap = min(hi, vhi) - max(lo, vlo)
    if overlap > 0 or (overlap == 0 and (lo == hi or vlo == vhi)):
        return
    what = f"{lo:g}" if lo == hi else f"{lo:g}:{hi:g}"
    if not tf.normalized:
        raise ValueError(f"{flag}: {what} lies outside the volume's value range "
                         f"{dlo:g} .. {dhi:g}, so no ray crosses it")
    name = f" {tf.name!r}" if tf.name else ""
    msg = (f"{flag}: {what} lies outside 0 .. 1, the volume's value range for the normalized "
           f"transfer function{name} (0..1 spans the data range {dlo:g} .. {dhi:g}")
    if dhi > dlo and dlo <= lo <= dhi and dlo <= hi <= dhi:
        n = [f"{(x - dlo) / (dhi - dlo):.4g}" for x in ((lo,) if lo == hi else (lo, hi))]
        msg += f"; data {what} is {':'.join(n)} there"
    msg += "), so no ray crosses it"
    raise ValueError(msg)


def _check_render_output(path: str, frames: int) -> None:
    """-o against --frames, before the input is read or anything rendered. A
    .gif without --frames is an error, not a default orbit: how many frames
    (and so how long the render takes) is the user's choice."""
    from .image import IMAGE_EXTENSIONS

    ext = os.path.splitext(path)[1].lower()
    stills = " ".join(IMAGE_EXTENSIONS)
    if frames > 1 and ext != ".gif":
        raise ValueError(f"-o/--output: an orbit (--frames {frames}) is written as a .gif, "
                         f"got {path!r}")
    if frames == 1 and ext == ".gif":
        raise ValueError(f"-o/--output: a .gif is an orbit animation: give --frames N (e.g. "
                         f"--frames 36, 10 degrees apart), or write a still image "
                         f"({stills}); got {path!r}")
    if frames == 1 and ext not in IMAGE_EXTENSIONS:
        raise ValueError(f"-o/--output: unknown image extension {ext or '(none)'!r} in "
                         f"{path!r}; expected {stills}, or .gif with --frames N")


def _interval_spec(spec: str, flag: str, values: int):
    """``V[:OPACITY][:R,G,B]`` (values=1) or ``LO:HI[:EXTINCTION][:R,G,B]``."""
    parts = spec.split(":")
    try:
        nums = [float(p) for p in parts[:values]]
        strength = float(parts[values]) if len(parts) > values else (0.5 if values == 1 else 1.0)
        rgb = tuple(float(c) for c in parts[values + 1].split(",")) if len(parts) > values + 1 \
            else (1.0, 0.55, 0.15)
    except ValueError:
        raise ValueError(f"{flag}: expected numbers in {spec!r}") from None
    if len(nums) != values or len(rgb) != 3 or len(parts) > values + 2:
        form = "V[:OPACITY][:R,G,B]" if values == 1 else "LO:HI[:EXTINCTION][:R,G,B]"
        raise ValueError(f"{flag}: expected {form}, got {spec!r}")
    if values == 1:
        return nums[0], rgb, strength
    return nums[0], nums[1], rgb, strength


def _print_gpus() -> int:
    from . import gpu

    found = gpu.adapters()
    if not found:
        print("no GPU adapter found (Vulkan, Metal or DX12): device='gpu' raises, "
              "device='auto' runs on the CPU")
        return 0
    for a in found:
        kind = "software" if a["software"] else "hardware"
        print(f"{a['name']}  [{a['backend']}, {a['device_type']}, {kind}]  {a['driver']}")
    try:
        d = gpu.device()
        print(f"device='gpu' uses: {d['name']} ({d['backend']})")
    except gpu.GpuError as e:
        print(f"device='gpu' fails: {e}")
    return 0


def cmd_info(args) -> int:
    if args.gpu:
        return _print_gpus()
    if args.input is None:
        raise ValueError("INPUT: expected a volume file or dataset:NAME (or --gpu)")
    vol = _open_input(args.input, args)
    a = vol.array
    lo, hi = vol.bounds
    print(f"shape    {vol.shape[2]} x {vol.shape[1]} x {vol.shape[0]} (x, y, z)  "
          f"[array {vol.shape}, z, y, x]")
    print(f"dtype    {vol.dtype}")
    print(f"spacing  {vol.spacing}")
    print(f"origin   {vol.origin}")
    print(f"bounds   {tuple(round(v, 6) for v in lo)} .. {tuple(round(v, 6) for v in hi)}")
    summary = vol.orientation_summary()
    if summary is not None:
        print(f"orientation  {summary}")
    axes = anatomical_axes(vol)
    names = {"R": "right", "L": "left", "A": "anterior", "P": "posterior", "S": "superior",
             "I": "inferior"}
    toward = [next(names[k] for k, e in axes.items() if e[i] > 0) for i in range(3)]
    known = "" if vol.source_space else " (assumed: the file does not say)"
    print(f"axes     +x {toward[0]}, +y {toward[1]}, +z {toward[2]}{known}")
    vmin, vmax = vol.range
    print(f"range    {vmin:.6g} .. {vmax:.6g}   mean {float(a.mean()):.6g}  "
          f"std {float(a.std()):.6g}")
    rlo, rhi = vol.robust_range
    print(f"window   {rlo:.6g} .. {rhi:.6g}   (p0.1 .. p99.9: what presets span in "
          f"'fieldray render', --range robust)")
    pcts = (1, 5, 25, 50, 75, 95, 99)
    q = np.percentile(a, pcts)
    print("percent  " + "  ".join(f"p{p}={v:.4g}" for p, v in zip(pcts, q, strict=True)))
    counts, edges = np.histogram(a, bins=args.bins, range=(vmin, vmax if vmax > vmin else vmin + 1))
    print("histogram (log-scaled bars)")
    top = np.log1p(counts).max() or 1.0
    for c, e0, e1 in zip(counts, edges[:-1], edges[1:], strict=False):
        bar = "#" * int(round(40 * np.log1p(c) / top))
        print(f"  {e0:>11.4g} .. {e1:<11.4g} {c:>10d} {bar}")
    return 0


def _multiple_of_8(spec: str) -> int:
    v = _int(8)(spec)
    if v % 8:
        raise argparse.ArgumentTypeError(f"expected a multiple of 8, got {v}")
    return v


def cmd_convert(args) -> int:
    from .bricks import SlabSource, write_bricked
    from .progress import duration
    from .resources import format_bytes

    if os.path.lexists(args.output) and not args.overwrite:
        raise FileExistsError(f"OUTPUT: {args.output!r} exists; --overwrite replaces it")
    ds = _dataset_spec(args.input)
    if ds is not None:  # analytic fields in slabs (bounded memory), others whole
        name, kw = ds
        table = datasets.SLABS if name in datasets.SLABS else datasets.BUILTIN
        source = _dataset(args.input, table, name, kw)
    else:
        hints = _input_hints(args.input, args)
        try:
            source = SlabSource.open(args.input, **hints)  # raw and .npy: memory-mapped
        except (ValueError, TypeError, OSError) as e:
            raise _input_error(args.input, e, args) from None
    t0 = time.perf_counter()
    with _bar(args, desc="converting", unit="layer") as bar:
        def progress(done, total):
            bar.total = total
            bar.update(done - bar.n)

        store = write_bricked(source, args.output, brick=args.brick, apron=args.apron,
                              bins=args.bins, plain=not args.no_plain, progress=progress,
                              overwrite=args.overwrite)
    if not args.quiet:
        nbz, nby, nbx = store.nbricks
        mm = store.minmax
        constant = int((mm[..., 0] == mm[..., 1]).sum())
        print(f"wrote {args.output}: {nbz * nby * nbx} bricks ({nbx}x{nby}x{nbz} of "
              f"{store.brick}^3 cells, apron {store.apron}), {constant} constant (a single "
              f"value: culled by any transfer function transparent there), "
              f"{format_bytes(store.nbytes_disk)} on disk, "
              f"{duration(time.perf_counter() - t0)}")
    return 0


def cmd_presets(args) -> int:
    from .transfer import TransferFunction

    for name in TransferFunction.presets():
        about = TransferFunction.preset_description(name)
        print(f"{name:<12} {about}" if about else name)
    return 0


def cmd_precompute_ambient(args) -> int:
    from .ambient import _name, cache_dir, precompute_ambient

    try:
        albedos = [float(a) for a in str(args.albedo).split(",")]
    except ValueError:
        raise ValueError(f"--albedo: expected a number or a list, got {args.albedo!r}") from None
    out = args.output
    if out is None:
        out = str(cache_dir())
    if len(albedos) > 1 or os.path.isdir(out) or not out.endswith(".npz"):
        os.makedirs(out, exist_ok=True)
        paths = [os.path.join(out, _name(a)) for a in albedos]
    else:
        paths = [out]
    for a, path in zip(albedos, paths, strict=False):
        t0 = time.perf_counter()
        t = precompute_ambient(a, n_theta=args.theta, n_tau=args.tau, n_g=args.g_count,
                               tau_max=args.tau_max, g_range=(-args.g_max, args.g_max),
                               paths=args.paths, seed=args.seed, threads=args.threads,
                               progress=not args.quiet)
        t.save(path)
        if not args.quiet:
            print(f"wrote {path} ({args.g_count}x{args.tau}x{args.theta}, albedo {a:g}, "
                  f"{args.paths} paths per entry, {time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_demo(args) -> int:
    from . import demo

    t0 = time.perf_counter()
    with _bar(args, desc="demo", unit="figure") as bar:
        def progress(done, total, name):
            bar.total = total
            bar.update()

        paths = demo.build(args.output, size2(args.size, "--size"), progress=progress)
    if not args.quiet:
        print(f"wrote {len(paths) - 1} images and index.html to {args.output} "
              f"in {time.perf_counter() - t0:.1f} s")
    return 0


def _sky_background(spec: str):
    """nebula --background: 'auto', 'none' / 'transparent', or a number."""
    s = spec.strip().lower()
    if s in ("auto", "none", "transparent"):
        return s
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto, none, transparent or a number, got "
                                         f"{spec!r}") from None


def _star_mask(spec: str):
    s = spec.strip().lower()
    if s in ("auto", "off"):
        return None if s == "off" else s
    try:
        return _float(0.0, lo_open=True)(spec)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected a number of sigmas > 0, off or auto, got "
                                         f"{spec!r}") from None


def _gamma(spec: str):
    if spec.startswith("radial:"):
        try:
            float(spec.split(":", 1)[1])
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected radial:K with a number K, got "
                                             f"{spec!r}") from None
        return spec
    try:
        g = float(spec)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or radial:K, got {spec!r}") \
            from None
    if not (math.isfinite(g) and g >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0 or radial:K, got {spec!r}")
    return g


def cmd_nebula(args) -> int:
    from . import nebula as N
    from .image import save_animation
    from .progress import note
    from .sortfirst.render import launched_ranks

    comm = None
    if launched_ranks() > 1:  # under mpiexec: the ranks reconstruct together (Section 7.6)
        from .sortfirst import world_comm

        comm = world_comm()
        if comm.Get_rank() != 0:  # rank 0 reports and writes
            args.quiet = True
    rank0 = comm is None or comm.Get_rank() == 0
    if comm is not None and args.device == "gpu":
        raise ValueError("--device: the reconstruction over ranks (mpiexec) projects on the "
                         "CPU; use --device cpu")
    if args.inclination and args.symmetry != "axial":
        raise ValueError("--inclination: tilts the symmetry axis: needs --symmetry axial")
    encoding = N.image_encoding(args.image) if args.encoding == "auto" else args.encoding
    image, header = N.load_image(args.image, encoding=encoding)
    channels = 1 if image.ndim == 2 else image.shape[2]
    N.check_outputs(args.output, channels, args.preview, args.log)
    star_mask = args.star_mask
    if star_mask == "auto":  # display images carry stars; FITS users decide
        star_mask = 5.0 if encoding == "srgb" else None
    image = N.prepare_image(image, background=args.background, star_mask=star_mask)
    ckpt = args.output + ".checkpoint.npz"
    if args.resume and not os.path.exists(ckpt):
        raise FileNotFoundError(f"--resume: no checkpoint {ckpt!r}")
    done = N.checkpoint_done(ckpt) if args.resume else [0] * channels
    if max(done) > args.iterations:
        note(f"note: the checkpoint holds {max(done)} iterations, more than --iterations "
             f"{args.iterations}: its model is written as it is", args.quiet)
    plan = N.plan(image.shape, args.symmetry, views=args.views, iterations=args.iterations,
                  size=args.size, budget=args.time_budget, axis_angle=args.axis_angle,
                  jitter=args.jitter, inclination=args.inclination,
                  constrain_front=args.constrain_front, inner=args.inner, seed=args.seed,
                  device=args.device)
    check_memory(plan.memory, "--size", f"a {plan.size}^3 reconstruction with {args.views} "
                 f"views")
    stars = "off" if star_mask is None else f"on ({star_mask:g} sigma; --star-mask off keeps " \
        f"stars)" if args.star_mask == "auto" else f"on ({star_mask:g} sigma)"
    note(f"fieldray nebula: {plan.describe(args.views, args.iterations, channels)}; pixels "
         f"read as {encoding}; star mask {stars}", args.quiet)
    bar = _bar(args, total=sum(max(args.iterations - d, 0) for d in done), desc="nebula",
               unit="it")

    def progress(c, i, x, info):
        bar.update()
        bar.set_postfix(residual=f"{info.residual[-1]:.2e}", refresh=False)

    t0 = time.perf_counter()
    try:
        vol, infos = N.reconstruct_nebula(
            image, args.symmetry, views=args.views, size=plan.size, gamma=args.gamma,
            constrain_front=args.constrain_front, inner=args.inner, iterations=args.iterations,
            axis_angle=args.axis_angle, jitter=args.jitter, seed=args.seed, callback=progress,
            checkpoint=ckpt, resume=args.resume, checkpoint_every=args.checkpoint_every,
            inclination=args.inclination, comm=comm, device=args.device)
    except KeyboardInterrupt:
        bar.close()
        if os.path.exists(ckpt):
            print(f"interrupted: checkpoint {ckpt} (iterations done: "
                  f"{N.checkpoint_done(ckpt)}); continue with --resume", file=sys.stderr)
        else:
            print("interrupted before the first iteration: no checkpoint", file=sys.stderr)
        return 130
    bar.close()
    if not rank0:
        return 0
    N.save_model(vol, args.output, header=header)
    os.remove(ckpt)
    written = [args.output]
    if args.log:
        N.write_log(infos, args.log)
        written += [args.log, os.path.splitext(args.log)[0] + ".png"]
    if args.preview:
        frames = N.orbit_images(vol, frames=args.preview_frames,
                                axis=N.preview_axis(args.symmetry, args.axis_angle))
        rgb = [np.repeat(f[..., None], 3, -1) if f.ndim == 2 else f for f in frames]
        save_animation([np.concatenate([f, np.ones_like(f[..., :1])], -1) for f in rgb],
                       args.preview, fps=12)
        written.append(args.preview)
    if not args.quiet:
        r = [f"{i.residual[-1]:.2e}" for i in infos]
        e = [f"{i.earth_residual[-1]:.2e}" for i in infos]
        print(f"reconstructed {vol.shape} in {time.perf_counter() - t0:.1f} s; residual {r}, "
              f"Earth view {e}; wrote {', '.join(written)}")
    return 0


def cmd_view(args) -> int:
    from .sortfirst.render import launched_ranks

    ranks = launched_ranks()
    rank0 = os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0")) == "0"
    if args.host not in ("127.0.0.1", "localhost", "::1") and rank0:
        print(f"fieldray view: serving on {args.host}: anyone who can reach it and has the "
              f"URL's token can use the viewer", file=sys.stderr)
    if args.flow:
        from .flow import FlowScene
        from .viewer.flow_app import FlowViewer

        if args.input is not None:
            raise ValueError("INPUT: --flow runs the flow simulation; give no volume")
        if ranks > 1:
            raise ValueError("--flow: the flow page runs in one process; start it without "
                             "mpiexec")
        w, h = size2(args.flow_size, "--flow-size")
        app = FlowViewer(FlowScene.scaled(w, h))
    else:
        from .viewer.app import Viewer

        if args.input is None:
            raise ValueError("INPUT: expected a volume (a file or dataset:NAME[:N]), or --flow")
        vol = _open_input(args.input, args)
        if ranks > 1 or args.memory_budget is not None:
            if args.device == "gpu":
                raise ValueError("--device: parallel rendering (mpiexec, --memory-budget) "
                                 "runs on the CPU; expected cpu or auto there")
            # Every rank renders (sort-first); rank 0 serves the page.
            from .progress import note
            from .viewer import ranks as viewer_ranks

            if vol.bricks is None:
                note(f"fieldray view: {args.input} is not bricked, so every rank reads all of "
                     f"it; 'fieldray convert {args.input} OUT.zarr' once makes each rank read "
                     f"only the bricks its part of the image needs", not rank0)
            viewer_ranks.view(vol, args.tf, port=args.port, host=args.host,
                              open_browser=not args.no_browser,
                              memory_budget=args.memory_budget, cache=args.cache,
                              balance=args.balance, brick=args.brick, shadows=args.shadows)
            return 0
        device = args.device
        if device == "gpu":
            from . import gpu

            gpu.device()  # GpuError now, not on the first frame
            device = "auto"  # frames the GPU does not render (> 8 lights) fall back
        app = Viewer(vol, args.tf, device=device)
    app.serve(port=args.port, host=args.host, open_browser=not args.no_browser)
    return 0


def _sizes(spec: str) -> list[int]:
    try:
        sizes = [int(v) for v in str(spec).split(",")]
    except ValueError:
        raise ValueError(f"--size: expected N or N1,N2,..., got {spec!r}") from None
    if any(n < 2 for n in sizes):
        raise ValueError(f"--size: expected sizes of at least 2, got {spec!r}")
    return sizes


def cmd_poisson(args) -> int:
    from . import poisson as P
    from .distributed.poisson import PRECONDITIONERS as OVER_RANKS
    from .sortfirst.render import launched_ranks

    sizes = _sizes(args.size)
    if args.dtype is None:
        args.dtype = "float64" if args.device == "cpu" else "float32"
    if args.rtol is None:
        args.rtol = 1e-6 if args.dtype == "float64" else 1e-5
    comm = None
    if launched_ranks() > 1:  # under mpiexec: the ranks solve together (Section 8.5)
        from .sortfirst import world_comm

        comm = world_comm()
        if comm.Get_rank() != 0:
            args.quiet, args.plot = True, None
        if np.dtype(args.dtype) != np.float64:
            raise ValueError("--dtype: the solver over ranks works in float64")
        if args.device != "cpu":
            raise ValueError("--device: the solver over ranks (mpiexec) runs on the CPU; use "
                             "--device cpu")
    if args.device == "gpu" and args.dtype != "float32":
        raise ValueError("--dtype: the GPU solver works in float32 (--device gpu)")
    everything = OVER_RANKS if comm is not None else \
        P.GPU_PRECONDS if args.device == "gpu" else P.PRECONDITIONERS
    names = list(everything) if args.precond == "all" else args.precond.split(",")
    for name in names:
        P._check_precond(name)
        if args.device == "gpu" and name not in P.GPU_PRECONDS:
            raise ValueError(f"--precond: the GPU solver takes {', '.join(P.GPU_PRECONDS)} "
                             f"(or all), got {name!r}")
        if comm is not None and name not in OVER_RANKS:
            raise ValueError(f"--precond: {name} does not run over ranks: its sweep goes "
                             f"through the whole grid in order (under mpiexec: "
                             f"{', '.join(OVER_RANKS)} or all)")
    if args.dim not in (2, 3):
        raise ValueError(f"--dim: expected 2 or 3, got {args.dim}")
    # About ten float64 vectors per cell (PCG's, the preconditioner's, b, x).
    check_memory(80.0 * max(sizes) ** args.dim, "--size",
                 f"a {max(sizes)}^{args.dim} problem")
    if args.plot:  # (checked before the solves, not after them)
        from .io import check_folder

        if not args.plot.lower().endswith((".png", ".pdf", ".svg")):
            raise ValueError(f"--plot: expected a .png, .pdf or .svg file, got {args.plot!r}")
        check_folder(args.plot, "--plot")
    studies = {}
    if not args.quiet and comm is not None:
        print(f"over {comm.Get_size()} ranks (slabs of planes, Section 8.5)")
    if not args.quiet:
        print(f"{'size':>10} {'precond':>10} {'iters':>6} {'setup':>9} {'total':>9} "
              f"{'per iter':>9} {'rel. residual':>13}  result")
    for n in sizes:
        studies[n] = {}
        for name in names:
            with _bar(args, desc=f"{n}^{args.dim} {name}", unit="it", leave=False) as bar:
                def progress(name, k, r, bar=bar):
                    bar.update(1)
                    bar.set_postfix(residual=f"{r:.2e}", refresh=False)

                extra = {"comm": comm} if comm is not None else {"threads": args.threads,
                                                                   "device": args.device}
                info = P.convergence_study(n, [name], rhs=args.rhs, rtol=args.rtol,
                                           dtype=args.dtype, seed=args.seed, ndim=args.dim,
                                           maxiter=args.maxiter, progress=progress,
                                           **extra)[name]
            studies[n][name] = info
            if not args.quiet:
                per = (info.seconds - info.setup_seconds) / max(info.iterations, 1)
                print(f"{str(n) + '^' + str(args.dim):>10} {name:>10} {info.iterations:>6} "
                      f"{info.setup_seconds:>8.3f}s {info.seconds:>8.3f}s {per * 1e3:>7.2f}ms "
                      f"{info.relative_residual:>13.2e}  "
                      f"{'converged' if info.converged else info.reason}")
    if args.plot:
        P.plot_convergence(studies, args.plot)
        if not args.quiet:
            print(f"wrote {args.plot}")
    # A solve that stopped short fails the command, so that scripts notice.
    stopped = [f"{n}^{args.dim} {name}" for n, row in studies.items()
               for name, info in row.items() if not info.converged]
    if stopped:
        print(f"not converged: {', '.join(stopped)}", file=sys.stderr)
        return 1
    return 0


def cmd_flow(args) -> int:
    from . import flow

    w, h = size2(args.size, "--size")
    if args.ftle and not 1 <= args.ftle_steps <= args.steps:
        raise ValueError(f"--ftle-steps: expected 1 to --steps ({args.steps}), "
                         f"got {args.ftle_steps}")
    ext = os.path.splitext(args.output)[1].lower()
    if ext not in (".mp4", ".gif"):
        raise ValueError(f"--output: expected a .mp4 or .gif file, got {args.output!r}")
    from .io import check_folder

    check_folder(args.output, "--output")
    scene = flow.FlowScene() if (w, h) == (410, 256) else flow.FlowScene.scaled(w, h)
    sim = flow.FlowSimulation(scene, dt=args.dt, viscosity=args.viscosity,
                              particles=args.particles, seed=args.seed,
                              record=args.ftle_steps if args.ftle else 0)
    with _bar(args, total=args.steps, desc="flow", unit="step") as bar:
        run = flow.animate(sim, args.output, steps=args.steps, every=args.every, fps=args.fps,
                           ftle_steps=args.ftle_steps if args.ftle else None, scale=args.scale,
                           progress=lambda k, info: bar.update())
    if not args.quiet:
        print(f"{args.steps} steps of {w}x{h} in {run.seconds:.1f} s ({run.solve_seconds:.1f} s "
              f"in the pressure solve); wrote {', '.join(run.written)}")
    return 0


def cmd_rrte(args) -> int:
    from . import rrte
    from .image import save_animation, save_image

    if args.scene is not None and args.scene.startswith("example:"):
        if args.example is not None:
            raise ValueError(f"scene: give {args.scene} or --example {args.example}, not both")
        args.scene, args.example = None, args.scene[len("example:"):]
    if (args.scene is None) == (args.example is None):
        raise ValueError("scene: give a scene file or example:NAME (one of "
                         f"{', '.join(rrte.examples())})")
    scene = rrte.Scene.example(args.example) if args.example else rrte.Scene.load(args.scene)
    for name in ("photons", "passes", "radius", "seed", "threads", "method"):
        if getattr(args, name) is not None:
            setattr(scene, name, getattr(args, name))
    if args.standard:
        scene.basic = False
    if args.symmetric_btdf:
        scene.symmetric_btdf = True
    if args.size is not None:
        scene.size = args.size
    if args.time is not None:
        scene.times = np.linspace(*args.time[:2], int(args.time[2]))
    ext = os.path.splitext(args.output)[1].lower()
    if ext not in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy"):
        raise ValueError(f"--output: expected .png, .jpg, .tif, .exr or .npy, got {args.output!r}")
    if args.preview is not None and not args.preview.lower().endswith((".gif", ".mp4")):
        raise ValueError(f"--preview: expected a .gif or .mp4 file, got {args.preview!r}")
    transient = scene.times is not None
    if transient and ext not in (".npy", ".exr"):
        raise ValueError("--output: a transient render (--time, or the scene's render.time) "
                         "writes .npy (t, h, w) or one .exr per frame (NAME.exr -> "
                         "NAME_0000.exr ...)")
    if transient and scene.emission is None and not args.quiet:
        print("note: the light has no emission profile (light.emission = { kind = \"pulse\", "
              "... }): it shines at all times, so every frame is the steady image",
              file=sys.stderr)
    w, h = scene.size
    note_ = f"{scene.photons} photons x {scene.passes} pass(es)" + \
        (" x 3 colours" if scene.colour() else "") + f", {w}x{h}" + \
        (f", {len(scene.times)} frames" if transient else "")
    t0 = time.perf_counter()
    done = []  # (passes, the average so far): what Ctrl-C keeps
    rc = 0

    def progress(k, image):
        done[:] = [(k, image)]
        bar.update()

    total = scene.passes * (3 if scene.colour() else 1)
    with _bar(args, total=total, desc="rrte", unit="pass") as bar:
        try:
            img = scene.render(callback=progress)
        except KeyboardInterrupt:
            if not done:
                print("interrupted before the first pass ended: nothing written",
                      file=sys.stderr)
                return 130
            k, img = done[0]
            print(f"interrupted: writing the average of the {k} pass(es) done",
                  file=sys.stderr)
            note_ = f"interrupted after {k} of {total} passes; " + note_
            rc = 130
    seconds = time.perf_counter() - t0
    frames = img if transient else img[None]
    peak = float(np.percentile(frames, 99.5)) if frames.max() > 0 else 1.0
    exposure = args.exposure / max(peak, 1e-30)

    colour = scene.colour()

    def rgba(a):  # radiance (grey without colours), opaque: the image is emission only
        v = np.asarray(a, np.float32)
        v = v if colour else np.repeat(v[..., None], 3, -1)
        return np.concatenate([v, np.ones_like(v[..., :1])], -1)

    written = [args.output]
    if ext == ".npy":
        np.save(args.output, img)
    elif transient:
        stem = os.path.splitext(args.output)[0]
        written = [f"{stem}_{k:04d}.exr" for k in range(len(frames))]
        for k, f in enumerate(frames):
            save_image(rgba(f), written[k])
    else:
        save_image(rgba(img if ext == ".exr" else img * exposure), args.output,
                   tone=args.tone)
    if args.preview:
        save_animation([rgba(f * exposure) for f in frames], args.preview, fps=args.fps,
                       tone=args.tone)
        written.append(args.preview)
    if not args.quiet:
        print(f"rrte: {note_} in {seconds:.1f} s; wrote {', '.join(written[:3])}"
              f"{' ...' if len(written) > 3 else ''}")
    return rc


def _image_size(spec: str):
    """--size WxH (argparse shows this message, not its own 'invalid value')."""
    try:
        return size2(spec, "--size")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--size: ")) from None


def _time_range(spec: str):
    """--time T0:T1:N (seconds)."""
    try:
        t0, t1, n = spec.split(":")
        t0, t1, n = float(t0), float(t1), int(n)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1:N (seconds, frames), got "
                                         f"{spec!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0 and n >= 1):
        raise argparse.ArgumentTypeError(f"expected T0 <= T1 and N >= 1, got {spec!r}")
    return (t0, t1, n)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fieldray", description="Compute and visualize scalar "
                                "fields on uniform grids.")
    p.add_argument("--version", action="version",
                   version=f"fieldray {__import__('fieldray').__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("render", help="render a volume to an image or an orbit GIF",
                       description="Ray-cast a volume to PNG/EXR/JPEG, or an orbit "
                       "animation to GIF with --frames: emission-absorption, or with --model "
                       "shadows, ambient occlusion or ambient volume scattering.")
    _add_input(r)
    _add_output(r, "output image (.png .exr .jpg .tif) or .gif with --frames")
    _add_size(r)
    _add_camera(r)
    _add_sampling(r)
    il = r.add_argument_group("optical models (thesis ch. 4 and 5)")
    il.add_argument("--model", choices=("auto", "ea", "shadow", "ao", "ambient", "interval"),
                    default="auto",
                    help="optical model: emission-absorption, single scattering with shadows, "
                    "ambient occlusion, ambient volume scattering, interval volumes [auto: "
                    "interval when the transfer function has isosurfaces or intervals (the "
                    "isosurface preset, --iso, --interval), else ea]")
    il.add_argument("--iso", action="append", metavar="V[:OPACITY][:R,G,B]",
                    help="interval model: an isosurface at V (the transfer function's units: "
                    "0..1 for presets) with scale-invariant opacity [0.5]; repeatable")
    il.add_argument("--interval", action="append", metavar="LO:HI[:EXT][:R,G,B]",
                    help="interval model: an interval volume with extinction EXT in "
                    "normalized interval space (full traversal: 1 - exp(-EXT)) [1]; repeatable")
    il.add_argument("--reconstruction", choices=("none", "explicit", "cubic"), default="cubic",
                    help="interval model: signal in a cell: linear between faces (cracks), "
                    "exact from 8 corners, Newton cubic from 4 samples [cubic]")
    il.add_argument("--light", action="append", metavar="SPEC",
                    help="point:X,Y,Z[:I], point:center[:I] or dir:DX,DY,DZ[:I] (I: intensity "
                    "or R,G,B); repeat for several lights [one directional light]")
    il.add_argument("--g", type=_float(-1.0, 1.0, True, True), default=0.0,
                    help="Henyey-Greenstein anisotropy, -1 < g < 1 [0]")
    il.add_argument("--radius", type=_float(0.5, 1024.0), default=8.0,
                    help="ambient radius in voxels, 0.5 to 1024 [8]")
    il.add_argument("--albedo", type=_float(0.0, 1.0), default=0.9, help="scattering albedo [0.9]")
    il.add_argument("--emission", type=_float(0.0), default=0.0, help="emission of the absorbing "
                    "part, times the colour [0]")
    il.add_argument("--ao-fill", type=_float(0.0), default=0.0, help="ambient-occlusion fill light "
                    "for --model ambient [0]")
    r.add_argument("--frames", type=_int(1), default=1, help="orbit frames (writes a GIF) [1]")
    _add_fps(r, 15.0, "GIF")
    _add_sort_first(r, "Under 'mpiexec -n N fieldray render ...' every rank renders one "
                    "region of the image (sort-first) from the bricks its view needs, and "
                    "rank 0 writes the image, the same image as one process. A bricked Zarr "
                    "store ('fieldray convert') is read lazily; other inputs are read whole "
                    "by every rank.", "renders a bricked store on one process within that "
                    "budget")
    r.add_argument("--device", choices=("cpu", "gpu", "auto"), default="cpu",
                   help="where to render: the GPU renders every model (see 'fieldray info "
                        "--gpu'); auto falls back to the CPU with a notice [cpu]")
    _add_threads(r)
    _add_quiet(r)
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("info", help="print shape, dtype, spacing, value range and histogram",
                       description="Describe INPUT: shape, type, spacing, orientation, value "
                       "range, percentiles and a histogram; or, with --gpu, the GPU adapters "
                       "fieldray finds and the one device=\"gpu\" would use.")
    _add_input(i, optional=True)
    i.add_argument("--bins", type=_int(1), default=16, help="histogram bins [16]")
    i.add_argument("--gpu", action="store_true",
                   help="list the GPU adapters (name, backend, type, software or hardware) "
                        "instead")
    i.set_defaults(func=cmd_info)

    cv = sub.add_parser("convert", help="write a volume as a bricked, chunked Zarr store",
                        description="Cut INPUT into bricks of --brick cells (thesis Section "
                        "6.4.1) with a shared border voxel and an apron, each one compressed "
                        "chunk of a Zarr v3 store, with per-brick min/max and a bit mask of "
                        "the values trilinear interpolation reaches (to cull bricks a transfer "
                        "function makes transparent), and the plain array with OME-Zarr "
                        "metadata for other viewers. Read slab by slab: raw and .npy inputs "
                        "are memory-mapped and dataset:marschner_lobb / dataset:hydrogen are "
                        "generated in slabs, so any size converts in the memory of a few brick "
                        "layers. Written completely or not at all.")
    _add_input(cv)
    cv.add_argument("output", metavar="OUTPUT", help="the store to write (a .zarr folder)")
    cv.add_argument("--brick", type=_int(2), default=128, help="cells per brick side [128]")
    cv.add_argument("--apron", type=int, choices=(1, 2), default=1,
                    help="voxels around each brick: 1 for gradients, 2 also for "
                    "pre-integration [1]")
    cv.add_argument("--bins", type=_multiple_of_8, default=64,
                    help="value bins of the per-brick masks, a multiple of 8 [64]")
    cv.add_argument("--no-plain", action="store_true",
                    help="do not write the plain OME-Zarr array beside the bricks")
    cv.add_argument("--overwrite", action="store_true", help="replace an existing OUTPUT")
    _add_quiet(cv)
    cv.set_defaults(func=cmd_convert)

    d = sub.add_parser("demo", help="render the built-in data sets to a folder with an "
                       "index page", description="Render the built-in data sets and the "
                       "thesis figures of ch. 4 and 5 (fieldray.demo.build) to a folder, with "
                       "an index.html showing them.")
    _add_output(d, "folder [fieldray-demo]", default="fieldray-demo")
    _add_size(d, what="each image's (or strip tile's)")
    _add_quiet(d)
    d.set_defaults(func=cmd_demo)

    vw = sub.add_parser("view", help="explore a volume in the browser (a local web app)",
                        description="Serve an interactive view of INPUT: the server renders "
                        "with fieldray and streams frames to a web page (drag to orbit, "
                        "shift-drag or right-drag to pan, wheel to zoom). Bound to 127.0.0.1 "
                        "with a random token in the URL, printed on standard output; Ctrl-C "
                        "stops it.")
    _add_input(vw, optional=True)
    vw.add_argument("--flow", action="store_true", help="instead of a volume: steer the 2-D "
                    "flow simulation of 'fieldray flow' live (thesis Section 8.7)")
    vw.add_argument("--flow-size", default="410x256", metavar="WxH",
                    help="--flow: the simulation's cells [410x256]")
    vw.add_argument("--tf", default="bands", help="preset name or a transfer-function JSON "
                    "[bands]")
    vw.add_argument("--port", type=_int(0), default=0, help="port [0: any free one]")
    vw.add_argument("--host", default="127.0.0.1", help="interface to bind [127.0.0.1: this "
                    "machine only]")
    vw.add_argument("--no-browser", action="store_true", help="do not open a browser")
    vw.add_argument("--device", choices=("cpu", "gpu", "auto"), default="cpu",
                    help="where frames are rendered: gpu renders them on the GPU (frames "
                         "with more than 8 lights on the CPU), auto does so where a GPU exists "
                         "[cpu]")
    _add_sort_first(vw, "Under 'mpiexec -n N fieldray view ...' every rank renders one region "
                    "of each frame (sort-first) and rank 0 serves the page; drags then use "
                    "only the reduced resolution (no coarse level) and the clipping box is "
                    "not available. A bricked Zarr store ('fieldray convert') is read lazily, "
                    "also by the slices and the histogram; other inputs are read whole by "
                    "every rank.", "renders a bricked store on one process within that "
                    "budget (as under mpiexec: no coarse level, no clipping box)")
    vw.set_defaults(func=cmd_view)

    ps = sub.add_parser("presets", help="list the shipped transfer-function presets")
    ps.set_defaults(func=cmd_presets)

    ne = sub.add_parser("nebula", help="reconstruct a 3D nebula from one telescope image "
                        "(thesis ch. 7)", description="Tomographic reconstruction of an "
                        "emission-only object with spherical or axial symmetry from a single "
                        "image (FITS, PNG, JPEG, TIFF; RGB per channel): FISTA with x >= 0 and "
                        "an l1 prior, optionally reproducing the observed (Earth) view. Ctrl-C "
                        "writes a checkpoint (OUTPUT.checkpoint.npz) that --resume continues "
                        "exactly.")
    ne.add_argument("image", metavar="IMAGE", help="telescope image (.fits .png .jpg .tif; "
                    "an alpha channel counts as coverage)")
    _add_output(ne, "model volume (.nrrd .nii .fits .npy; RGB: .npy or .fits)")
    ne.add_argument("--symmetry", choices=("spherical", "axial"), default="axial",
                    help="assumed symmetry [axial]")
    ne.add_argument("--axis-angle", type=_float(), default=0.0, help="axial: the symmetry axis "
                    "in degrees from the image's up, towards the right [0]; without jitter "
                    "the problem separates into slices along the axis (fast)")
    ne.add_argument("--jitter", type=_float(0.0), default=0.0, help="axial: random tilt of the "
                    "axis per view, degrees [0]; needs the full 3D solver (much slower)")
    ne.add_argument("--inclination", type=_float(-89.0, 89.0), default=0.0,
                    help="axial: the tilt of the axis out of the image plane towards the "
                    "observer, degrees (ring nebulae seen almost face-on) [0]; non-zero needs "
                    "the 3D solver (slower)")
    ne.add_argument("--views", type=_int(1), default=64, help="virtual cameras [64]")
    ne.add_argument("--size", type=_int(4), default=None, help="volume side in voxels [auto: "
                    "the image's larger side, or less if the estimate exceeds --time-budget; "
                    "the estimate is printed before the run]")
    ne.add_argument("--time-budget", type=_float(0.0, lo_open=True), default=300.0,
                    metavar="SECONDS", help="what the automatic --size aims to finish in "
                    "[300: 5 minutes]")
    ne.add_argument("--encoding", choices=("auto", "srgb", "linear"), default="auto",
                    help="how pixel values encode light [auto: sRGB for 8-bit images and "
                    "16-bit PNG, linear for FITS and 16-bit/float TIFF]")
    ne.add_argument("--gamma", type=_gamma, default=0.0, help="l1 weight: a number or radial:K "
                    "(growing with the distance from the centre) [0]")
    ne.add_argument("--constrain-front", action="store_true", help="reproduce the observed "
                    "view exactly (alternating projections)")
    ne.add_argument("--inner", type=_int(1), default=4, help="projections per iteration for "
                    "--constrain-front [4]")
    ne.add_argument("--iterations", type=_int(1), default=100, help="FISTA iterations, counted "
                    "from the start of the run also with --resume [100]")
    ne.add_argument("--background", type=_sky_background, default="auto", help="sky level to "
                    "subtract: auto (border median), a value, or none / transparent (the sky "
                    "is already zero, e.g. transparent pixels of a PNG) [auto]")
    ne.add_argument("--star-mask", type=_star_mask, default="auto", metavar="SIGMA|off|auto",
                    help="remove stars: pixels more than SIGMA noise deviations above their "
                    "5x5 median and by half of it [auto: 5 for sRGB images, which carry "
                    "stars, off for FITS]")
    ne.add_argument("--preview", help="orbit animation of the model (.gif)")
    ne.add_argument("--preview-frames", type=_int(1), default=36, help="frames of --preview [36]")
    ne.add_argument("--log", help="convergence log (.csv or .json, with a .png plot)")
    ne.add_argument("--resume", action="store_true", help="continue from the checkpoint of "
                    "an interrupted run")
    ne.add_argument("--device", choices=("cpu", "gpu", "auto"), default="cpu",
                    help="where the projector runs: gpu on the GPU (the 3D projector, "
                         "timed there for the estimate; see 'fieldray info --gpu'), auto there "
                         "where one exists and the views need the 3D projector [cpu]")
    ne.add_argument("--checkpoint-every", type=_int(1), default=None, metavar="N",
                    help="also write the checkpoint every N iterations (against crashes) "
                    "[only on Ctrl-C]")
    _add_seed(ne, "random views / jitter")
    _add_quiet(ne)
    ne.set_defaults(func=cmd_nebula)

    pa = sub.add_parser("precompute-ambient", help="path-trace the pre-integrated table of "
                        "ambient volume scattering (thesis Section 4.4.1)",
                        description="Monte-Carlo path tracing of the light leaving a "
                        "homogeneous unit sphere lit by a parallel front, over the angle, the "
                        "ambient extinction and the HG anisotropy. The default tables ship with "
                        "fieldray; generated ones go to the user cache, where rendering finds "
                        "them.")
    pa.add_argument("--albedo", default="0.9", help="albedo, or a comma-separated list [0.9]")
    _add_output(pa, "output .npz (one albedo) or folder [user cache: $FIELDRAY_CACHE or "
                "~/.cache/fieldray]", required=False)
    pa.add_argument("--paths", type=int, default=1024, help="paths per entry [1024]")
    pa.add_argument("--theta", type=int, default=256, help="angles over [0, pi] [256]")
    pa.add_argument("--tau", type=int, default=256, help="extinctions over [0, tau-max] [256]")
    pa.add_argument("--tau-max", type=float, default=20.0, help="largest r*sigma [20]")
    pa.add_argument("--g-count", type=int, default=19, help="anisotropies [19]")
    pa.add_argument("--g-max", type=float, default=0.9, help="anisotropy range +-g-max [0.9]")
    _add_seed(pa)
    _add_threads(pa)
    _add_quiet(pa)
    pa.set_defaults(func=cmd_precompute_ambient)

    po = sub.add_parser("poisson", help="solve the Dirichlet Poisson box problem and compare "
                        "preconditioners (convergence plots as in thesis Figs. 8.4-8.7)",
                        description="Solve -laplace(x) = b on an N^3 (or N^2) box with zero "
                        "Dirichlet boundary, with PCG and the chosen preconditioners; print "
                        "iterations and times, optionally plot residual against iteration "
                        "and time.")
    po.add_argument("--size", default="64", help="grid size N, or a list N1,N2,... [64]")
    po.add_argument("--dim", type=int, default=3, help="2 or 3 [3]")
    po.add_argument("--precond", default="ip", help="none, jacobi, ssor, block-ssor, ip, mg, "
                    "a comma-separated list, or 'all' [ip]")
    po.add_argument("--rhs", choices=("ones", "random"), default="ones", help="right-hand "
                    "side [ones]")
    po.add_argument("--rtol", type=float, default=None, help="relative tolerance on the true "
                    "residual [1e-6; 1e-5 in float32, which cannot reach much less]")
    po.add_argument("--dtype", choices=("float64", "float32"), default=None,
                    help="solver precision [float64; float32 with --device gpu or auto]")
    po.add_argument("--device", choices=("cpu", "gpu", "auto"), default="cpu",
                    help="where PCG iterates: gpu on the GPU in float32 (none, jacobi, ip, "
                         "mg), auto there where one exists [cpu]")
    po.add_argument("--maxiter", type=int, default=None, help="iteration limit "
                    "[10 N + 100]")
    _add_seed(po, "random right-hand side")
    po.add_argument("--plot", default=None, help="write a convergence plot (.png/.pdf/.svg)")
    _add_threads(po)
    _add_quiet(po)
    po.set_defaults(func=cmd_poisson)

    rr = sub.add_parser("rrte", help="render a refracting, scattering medium by photon "
                        "mapping with curved light paths (thesis ch. 3)",
                        description="Photon mapping for the refractive radiative transfer "
                        "equation: photons follow the ray equation of geometric optics "
                        "through the scene's media, refract and reflect at its surfaces, and "
                        "are gathered by curved view rays with basic radiance; with --time, "
                        "transient frames of a pulsed light. Scenes are TOML files ([medium], "
                        "[[surface]], [light], [camera], [render]; see the shipped "
                        "example:NAME scenes).")
    rr.add_argument("scene", nargs="?", help="a scene file (.toml or .json), or "
                    "example:NAME for a shipped one")
    rr.add_argument("--example", help="a shipped scene: sugar-laser, light-echo, mixing-cup, "
                    "glass-spheres, cocktail, mirage, nebula-echo")
    rr.add_argument("-o", "--output", required=True,
                    help=".png/.jpg/.tif (auto exposure), .exr (linear) or .npy (the "
                    "radiance array; (t, h, w) with --time, a last axis of 3 with colours)")
    rr.add_argument("--photons", type=_int(1), help="photons per pass (the scene's)")
    rr.add_argument("--passes", type=_int(1),
                    help="progressive passes with shrinking radii (the scene's, default 1)")
    rr.add_argument("--radius", type=_float(0.0, lo_open=True),
                    help="the first pass's gathering radius (world units)")
    rr.add_argument("--size", type=_image_size, help="image WxH")
    rr.add_argument("--time", type=_time_range, metavar="T0:T1:N",
                    help="transient frames at N camera times from T0 to T1 seconds")
    rr.add_argument("--seed", type=_int(0))
    rr.add_argument("--method", choices=("rk4", "euler", "snell"),
                    help="how curved steps are integrated (default rk4; the others for the "
                    "thesis's comparisons)")
    rr.add_argument("--standard", action="store_true",
                    help="the standard radiance estimate instead of basic radiance (wrong "
                    "where n varies: for comparison)")
    rr.add_argument("--symmetric-btdf", action="store_true",
                    help="the incorrect symmetric BTDF at refracting surfaces (for comparison)")
    _add_threads(rr)
    rr.add_argument("--preview", help="an animated .gif/.mp4 of the frames")
    rr.add_argument("--fps", type=_float(0.0, lo_open=True), default=6.0)
    rr.add_argument("--exposure", type=_float(0.0, lo_open=True), default=0.9,
                    help="the value the 99.5th percentile maps to in previews (default 0.9)")
    rr.add_argument("--tone", choices=("clip", "reinhard", "filmic"), default="clip")
    rr.add_argument("-q", "--quiet", action="store_true")
    rr.set_defaults(func=cmd_rrte)

    fl = sub.add_parser("flow", help="2D Navier-Stokes flow around an obstacle (thesis "
                        "Fig. 8.3): pressure + tracers animation, FTLE images",
                        description="Simulate the box of thesis Fig. 8.3 (inflow on the left, "
                        "a square obstacle, three pressure outlets, no-slip walls) with the "
                        "PCG pressure projection; write colour-mapped pressure with tracer "
                        "particles as PNG frames (OUTPUT_frames/) and an animation, and with "
                        "--ftle the forward (red) and backward (blue) FTLE of the last "
                        "--ftle-steps steps (fieldray.flow.animate).")
    _add_output(fl, "animation, .mp4 or .gif [flow.mp4]", default="flow.mp4")
    fl.add_argument("--steps", type=int, default=240, help="time steps [240]")
    fl.add_argument("--every", type=int, default=2, help="write a frame every N steps [2]")
    _add_fps(fl, 30.0)
    fl.add_argument("--ftle", action="store_true", help="also write FTLE images")
    fl.add_argument("--ftle-steps", type=int, default=80, help="FTLE integration window in "
                    "steps [80]")
    _add_size(fl, "410x256", "box in cells (the geometry scales with it),")
    fl.add_argument("--dt", type=float, default=0.5, help="time step (cells per unit "
                    "inflow speed) [0.5]")
    fl.add_argument("--viscosity", type=float, default=0.02, help="kinematic viscosity "
                    "[0.02]")
    fl.add_argument("--particles", type=_int(0), default=20000, help="tracer particles [20000]")
    fl.add_argument("--scale", type=_int(1), default=2, help="pixels per cell [2]")
    _add_seed(fl, "tracer")
    _add_quiet(fl)
    fl.set_defaults(func=cmd_flow)
    return p


def subcommands(parser: argparse.ArgumentParser | None = None) -> dict:
    """``{name: subparser}`` of the command line (for documentation and tests)."""
    parser = parser or build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


class _StdoutClosed(Exception):
    """Standard output's reader went away (``fieldray info X | head -1``)."""


class _GuardedStdout:
    """``sys.stdout`` during a command: a broken pipe on it (and only on it: a
    dead ffmpeg pipe or socket is still an error) becomes :class:`_StdoutClosed`."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, s):
        try:
            return self._stream.write(s)
        except BrokenPipeError:
            raise _StdoutClosed from None

    def flush(self):
        try:
            self._stream.flush()
        except BrokenPipeError:
            raise _StdoutClosed from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


#: Exit status after the reader of stdout went away: what a shell reports for a
#: Unix tool ended by SIGPIPE (128 + 13), without Python's traceback or message.
EXIT_PIPE = 141


def _drop_stdout(stream) -> None:
    """Point ``stream``'s file descriptor at /dev/null, so the interpreter's
    final flush of what is still buffered does not report the pipe again."""
    try:
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
    except (AttributeError, OSError, ValueError):  # not a real file (captured output)
        return
    try:
        os.dup2(null, fd)
    finally:
        os.close(null)


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version (0) and usage errors (2): a return code
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    stdout = sys.stdout
    sys.stdout = _GuardedStdout(stdout)
    shown = warnings.showwarning
    # Notices (a fallback to the CPU, ...) as one line, not a source line.
    warnings.showwarning = lambda message, *a, **k: print(
        f"fieldray {args.command}: {message}", file=sys.stderr)
    try:
        rc = args.func(args)
        sys.stdout.flush()  # a closed reader shows here, not at interpreter exit
        return rc
    except _StdoutClosed:  # as Unix tools do on SIGPIPE: stop, quietly
        _drop_stdout(stdout)
        return EXIT_PIPE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, MemoryError, RuntimeError) as e:
        if isinstance(e, RuntimeError) and type(e).__name__ not in ("SortFirstError",
                                                                     "GpuError"):
            raise
        # Under mpiexec every rank fails with the same error: rank 0 says it.
        if os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0")) == "0":
            print(f"fieldray {args.command}: error: {e}", file=sys.stderr)
        return 2
    finally:
        sys.stdout = stdout
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
