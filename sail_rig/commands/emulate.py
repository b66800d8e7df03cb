"""``sail-rig emulate DEVICE``: serve a wire-level simulated device.

Prints the device path (``--pty``) or URL (``--tcp``) to open on its first
line, then serves until interrupted.  Each emulator module registered in
``EMULATORS`` provides ``add_arguments(parser)`` (its fault options) and
``serve(args, transport, host, port, announce)``, where ``announce(url)``
prints the first line; ``EMULATOR_HELP`` holds the line its ``--help`` starts with.
"""

from __future__ import annotations

import errno
import importlib
import signal
import sys

from sail_rig.errors import UserError

NAME = "emulate"
HELP = "Serve a wire-level simulated device (ESP301, AZ Modbus drives, SS-330)."
DESCRIPTION = """\
Serve a simulated device on a pseudo-terminal or a TCP port, speaking the device's own
protocol, so that a driver (ours or another program) can be tried without hardware.
The first line printed is the device path or URL to open (a /dev/pts path, or
socket://HOST:PORT, tcp://HOST:PORT for the Modbus drives); it then serves until
Ctrl-C. Each device's --help lists its fault options.

  sail-rig emulate esp301 --pty
  sail-rig emulate ss330 --tcp 127.0.0.1:5021 --crc-error-p 0.01

What each emulator implements of its protocol: docs/protocols.md.
"""

EMULATORS: dict[str, str] = {
    "esp301": "sim_backends.esp301_emulator",
    "modbus": "sim_backends.modbus_emulator",
    "ss330": "sim_backends.nsp_emulator",
}
EMULATOR_HELP: dict[str, str] = {
    "esp301": "Newport ESP301 motion controller (ASCII), three axes of a simulated rotary table.",
    "modbus": "Oriental Motor AZ drives (Modbus RTU on a pty, or Modbus TCP), stations 1, 2, 3.",
    "ss330": "Sinclair SS-330 sun sensor (NSP over SLIP), with stand-in images of four peaks.",
}

# The line speeds each device has (docs/protocols.md): the ESP301's RS-232 port and its USB port;
# the AZ drives' RS-485 settings. The SS-330's is configuration: any standard rate.
BAUDRATES: dict[str, tuple[int, ...]] = {
    "esp301": (19200, 921600),
    "modbus": (9600, 19200, 38400, 57600, 115200, 230400),
}
STANDARD_BAUDRATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                      921600, 1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)


def baudrate_type(device: str):
    """An argparse type: a line speed the device has (a pty models only standard rates)."""
    import argparse

    rates = BAUDRATES.get(device, STANDARD_BAUDRATES)
    what = {"esp301": "the ESP301's line speeds", "modbus": "the AZ drives' line speeds"}.get(device)

    def check(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v not in rates and what:
            raise argparse.ArgumentTypeError(f"must be one of {', '.join(map(str, rates))} ({what}), got {text}")
        if v not in rates:
            raise argparse.ArgumentTypeError(f"must be a standard line speed ({rates[0]}, ..., 9600, ..., 115200, "
                                             f"..., {rates[-1]}), got {text}")
        return v

    check.__name__ = "baudrate"
    return check


def add_arguments(parser):
    from ._common import host_port

    sub = parser.add_subparsers(dest="device", metavar="DEVICE", required=True)
    for name, modname in EMULATORS.items():
        mod = importlib.import_module(modname)
        p = sub.add_parser(name, help=EMULATOR_HELP.get(name) or (mod.__doc__ or name).splitlines()[0])
        g = p.add_mutually_exclusive_group()
        g.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal (the default)")
        g.add_argument("--tcp", metavar="HOST:PORT", type=host_port,
                       help="serve on TCP, e.g. 127.0.0.1:5020 (port 0: any free port; a host other than "
                            "loopback makes the emulator reachable from other machines)")
        rates = (f"this device's: {', '.join(map(str, BAUDRATES[name]))}" if name in BAUDRATES
                 else "any standard rate")
        p.add_argument("--baudrate", type=baudrate_type(name), default=None,
                       help="line speed with --pty: a client opening the pty at another speed gets junk, as on a "
                            "real line; the SS-330's replies take the line's time, also on --tcp (default: the "
                            f"device's, 19200 for ESP301 and AZ, 115200 for SS-330; {rates})")
        mod.add_arguments(p)
        p.set_defaults(_emulator=mod)


def _terminate(signum, frame):
    """SIGTERM ends the serve loop as Ctrl-C does."""
    raise KeyboardInterrupt


def _announce(url: str) -> None:
    print(url, flush=True)


def run(args) -> int:
    from ._common import check_can_listen, is_loopback

    host, port = ("127.0.0.1", 0)
    transport = "pty"
    if args.tcp and args.baudrate is not None and args.device != "ss330":
        raise UserError(f"--baudrate is the line speed of --pty; the {args.device} emulator on --tcp has no line")
    if args.tcp:
        transport = "tcp"
        host, port = args.tcp  # checked by _common.host_port
        check_can_listen(host, port)  # one line (port in use, no such address) before anything starts
        if not is_loopback(host):
            print(f"sail-rig emulate: warning: listening on {host}:{port}, reachable from other machines "
                  "(the emulator has no authentication); use 127.0.0.1 to keep it local", file=sys.stderr)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        args._emulator.serve(args, transport, host, port, _announce)
    except KeyboardInterrupt:
        print("emulator stopped", file=sys.stderr)
    except OSError as exc:
        if exc.errno in (errno.EADDRINUSE, errno.EACCES, errno.EADDRNOTAVAIL):  # lost a race since the check
            raise UserError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
        raise
    return 0
