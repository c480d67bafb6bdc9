"""The camera viewer: the camera in a gravity-aligned world, with pitch / roll / FoV sliders.

    python -m apps.camera_viewer                                 # a synthetic street (seed 0)
    python -m apps.camera_viewer --seed 7 --port 8090
    python -m apps.camera_viewer --image photo.jpg [--checkpoint ctrl-c.pth]
    python -m apps.camera_viewer --yud ../shared/data/yud_train/gt.csv --index 3
    python -m apps.camera_viewer --panorama pano.jpg

Serves a viser page (127.0.0.1 unless --host says otherwise) and prints its URL. The camera's
frustum (textured with the image), axes, up vector, zenith ray and horizon stand in a y-up
world with a ground grid and the horizon plane; ground truth and prediction side by side.
For a synthetic scene or a panorama the sliders move the true camera and the view is re-rendered
(or re-cropped) from it; for an image file or a York Urban record they move the prediction over
the fixed image. Predictions come from ``ctrlc calibrate``'s route: the network with
--checkpoint, else the shipped demo weights, else the classical estimator. Ctrl-C stops it, and
so do SIGTERM and SIGHUP (the server stopped, the port freed, exit code 0).
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time

from apps.flags import cli_text

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(EXIT_BAD_INPUT)


def _integer(low: int, high: int | None, what: str):
    """An argparse type: an integer in [low, high] (high None: no upper bound)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if value < low or (high is not None and value > high):
            bound = f"must be >= {low}" if high is None else f"must be in {low}..{high}"
            raise argparse.ArgumentTypeError(f"{bound}, got {value}")
        return value
    return parse


_port = _integer(0, 65535, "a port number")  # 0: any free port
_non_negative_int = _integer(0, None, "an integer")


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(prog="camera_viewer", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="Only one of --image, --yud, --panorama, --seed (default: --seed 0). Bad input: one line "
                       "on stderr, exit code 2.")
    p.add_argument("--port", type=_port, default=8080, metavar="P",
                   help="port to serve on (default 8080; viser takes the next free one if it is taken, see --strict-port)")
    p.add_argument("--host", default="127.0.0.1", metavar="H",
                   help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 for every interface: "
                        "whoever reaches the page can load any image file this machine can read)")
    p.add_argument("--strict-port", action="store_true", help="fail (exit 2) instead of moving to another port")
    p.add_argument("--exit-after", type=_seconds, metavar="SECONDS", help="stop after this many seconds (scripted use)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--image", metavar="PATH", help="an image file, calibrated as `ctrlc calibrate` does")
    src.add_argument("--yud", metavar="GT_CSV", help="a York Urban gt.csv (with --index)")
    src.add_argument("--panorama", metavar="PATH", help="a gravity-aligned 2:1 equirectangular panorama")
    src.add_argument("--seed", type=_non_negative_int, metavar="N", help="a synthetic scene (default: seed 0)")
    p.add_argument("--index", type=_non_negative_int, metavar="K", help="with --yud: the 0-based record in GT_CSV (default 0)")
    p.add_argument("--checkpoint", metavar="CKPT",
                   help="trained weights for the predictions (default: the shipped demo weights, else the classical estimator)")
    args = p.parse_args(argv)
    if args.index is not None and args.yud is None:
        p.error("--index needs --yud GT_CSV")
    return args


def source_request(args):
    from ctrlc_viz.viser_gui import SourceRequest

    if args.image:
        return SourceRequest("image file", path=args.image)
    if args.yud:
        return SourceRequest("York Urban", path=args.yud, index=args.index or 0)
    if args.panorama:
        return SourceRequest("panorama", path=args.panorama)
    return SourceRequest("synthetic", seed=args.seed or 0)


def check_host(host: str) -> None:
    """Raise ValueError (one line) when ``host`` cannot be listened on (viser would retry 1000
    ports and then wait forever)."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        family, _, _, _, address = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind(address)
    except (OSError, UnicodeError) as err:
        raise ValueError(f"cannot listen on --host {host}: {getattr(err, 'strerror', None) or err}") from None


def serve(viewer, exit_after: float | None) -> None:
    """Block until Ctrl-C or ``exit_after`` seconds."""
    deadline = None if exit_after is None else time.monotonic() + exit_after
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.1 if deadline is None else min(0.1, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        print("camera viewer: interrupted, stopping", flush=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    from apps.signals import interrupt_exit_code, stop_signals_as_ctrl_c

    with stop_signals_as_ctrl_c():
        try:
            return _run(args)
        except KeyboardInterrupt:  # before the server started
            print("camera viewer: interrupted", flush=True)
            return interrupt_exit_code()


def _run(args) -> int:
    from ctrlc_viz.camera_viewer import open_source, start_server, stop_server

    request = source_request(args)
    try:
        check_host(args.host)
        source = open_source(request)
    except ValueError as err:  # ImageError, DatasetFormatError: one line naming the file
        return _bad_input(err)
    server = viewer = None
    try:
        server = start_server(args.host, args.port)
        port = int(server.get_port())
        if args.port and port != args.port:
            if args.strict_port:
                return _bad_input(f"port {args.port} is in use (--strict-port)")
            print(f"camera viewer: port {args.port} is in use; serving on port {port} instead", flush=True)
        from ctrlc_core.calibrate import CheckpointLoadError, build_calibrator
        from ctrlc_viz.camera_viewer import CameraViewer

        try:
            calibrator, notes = build_calibrator(args.checkpoint)
            notes = [cli_text(n) for n in notes]
        except (ValueError, OSError, CheckpointLoadError) as err:
            return _bad_input(err)
        for note in notes:
            print(f"camera viewer: {note}", flush=True)
        viewer = CameraViewer(source, calibrator, notes, host=args.host, port=port, request=request, server=server)
        listening = " (listening on every interface)" if args.host in ("0.0.0.0", "::") else ""
        print(f"camera viewer: {viewer.url} (port {viewer.port}){listening}", flush=True)
        serve(viewer, args.exit_after)
    except KeyboardInterrupt:  # while starting
        print("camera viewer: interrupted, stopping", flush=True)
    finally:
        if viewer is not None:
            viewer.stop()
        elif server is not None:
            stop_server(server)
    print("camera viewer: stopped", flush=True)
    return 0


def _bad_input(err) -> int:
    print(f"camera_viewer: error: {' '.join(cli_text(err).split())}", file=sys.stderr)
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
