"""The ``rehab`` command: one entry point for the law, the simulator and the benchmarks."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controller.law import LawParams, ParameterError, radii
from controller.law.presets import SIM_DEFAULT


def _law_arguments(parser: argparse.ArgumentParser, *, a_h_default: float | None) -> None:
    defaults = LawParams()
    parser.add_argument("--a-h", type=float, default=a_h_default, help="H-DR radius a_h, m")
    parser.add_argument("--a", type=float, default=None, help="stiffness steepness a, 1/m²")
    parser.add_argument("--k1", type=float, default=None, help="stiffness scale k1, N/m")
    parser.add_argument(
        "--p", type=float, default=None, help=f"R-DR threshold p (default {defaults.p:g})"
    )
    parser.add_argument("--h-t", type=float, default=None, help="TS-SR width h_t, m")
    parser.add_argument("--beta", type=float, default=None, help="RR half-angle β, degrees")
    parser.add_argument(
        "--a-r-reading",
        choices=("paper", "exact"),
        default=None,
        help="how a_r solves k_p/k1 = p (default paper)",
    )


def _law_overrides(args: argparse.Namespace) -> dict[str, Any]:
    values = {
        "a_h": args.a_h,
        "a": args.a,
        "k1": args.k1,
        "p": args.p,
        "h_t": args.h_t,
        "beta": None if args.beta is None else math.radians(args.beta),
        "a_r_reading": args.a_r_reading,
    }
    return {k: v for k, v in values.items() if v is not None}


def _cmd_regions(args: argparse.Namespace) -> int:
    params = LawParams(**_law_overrides(args))
    r = radii(params)
    if args.json:
        print(
            json.dumps(
                {
                    **r.as_dict(),
                    "a": params.a,
                    "p": params.p,
                    "h_t": params.h_t,
                    "a_r_reading": params.a_r_reading,
                }
            )
        )
        return 0
    print(
        f"a = {params.a:g} 1/m², p = {params.p:g}, h_t = {params.h_t:g} m, "
        f"a_r reading: {params.a_r_reading}"
    )
    if args.a is None:
        print(
            f"  (a = {params.a:g} is the paper's; the product's recovery stages use "
            f"a = {SIM_DEFAULT.a:g} 1/m²: add --a {SIM_DEFAULT.a:g} for their bands)"
        )
    print(f"  H-DR   free band        r ≤ a_h = {r.a_h:.4f} m")
    print(
        f"  R-DR   restoring band   r ≤ a_r = {r.a_r:.4f} m"
        f"  (stiffness peaks at a_i = {r.a_i:.4f} m)"
    )
    print(f"  TS-SR  transition       r < a_t = {r.a_t:.4f} m")
    print(f"  SS-SR  safety stop      r ≥ a_t = {r.a_t:.4f} m")
    return 0


PAPER_SCENARIOS = ("paper-i", "paper-ii", "paper-iii")


def _cmd_paper(args: argparse.Namespace) -> int:
    from controller.sim.paper import format_figures, plot_paper_test, run_paper_test

    if _law_overrides(args) or args.duration is not None:
        print(
            f"rehab sim: {args.scenario} runs the paper's test as specified; "
            "law options and --duration do not apply",
            file=sys.stderr,
        )
        return 2
    key = args.scenario.removeprefix("paper-")
    fig, runs = run_paper_test(key, seed=args.seed, kinematics=args.kinematics)
    if args.plot:
        fig["plot"] = str(plot_paper_test(key, runs, args.plot))
    if args.json:
        print(json.dumps(fig))
    else:
        print(format_figures(fig))
        if "plot" in fig:
            print(f"  plot written to {fig['plot']}")
    return 0


def _cmd_sim(args: argparse.Namespace) -> int:
    from controller.sim.metrics import metrics
    from controller.sim.scenarios import SCENARIOS, run_scenario

    if args.scenario in PAPER_SCENARIOS:
        return _cmd_paper(args)
    if args.scenario not in SCENARIOS:
        valid = ", ".join([*sorted(SCENARIOS), *PAPER_SCENARIOS])
        print(
            f"rehab sim: unknown scenario {args.scenario!r}; choose one of: {valid}",
            file=sys.stderr,
        )
        return 2
    overrides = _law_overrides(args)
    if args.kinematics == "xy":
        return _cmd_sim_gantry(args, overrides)
    result = run_scenario(args.scenario, duration=args.duration, seed=args.seed, **overrides)
    summary = metrics(result)
    if args.plot:
        from controller.sim.plot import plot_run

        summary["plot"] = str(plot_run(result, args.plot))
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 0


def _cmd_sim_gantry(args: argparse.Namespace, overrides: dict[str, Any]) -> int:
    """``rehab sim --kinematics xy``: the scenario on the simulated XY gantry."""
    from controller.sim.gantry import gantry_metrics, run_gantry_scenario

    if args.plot:
        print(
            "rehab sim: --plot draws 2-link runs only (the gantry's paper tests plot)",
            file=sys.stderr,
        )
        return 2
    m = gantry_metrics(
        run_gantry_scenario(args.scenario, duration=args.duration, seed=args.seed, **overrides)
    )
    if args.json:
        print(json.dumps(m))
        return 0
    r, tf = m["radii_m"], m["time_fraction"]
    print(f"scenario {m['scenario']} on the XY gantry: {m['duration_s']:.1f} s simulated")
    print(f"  radii: a_h {r['a_h']:.3f}  a_r {r['a_r']:.3f}  a_t {r['a_t']:.3f} m")
    print("  time per region: " + "  ".join(f"{k} {v * 100:.1f}%" for k, v in tf.items()))
    print(
        f"  error to the desired point: RMS {m['rms_error_m'] * 100:.2f} cm, "
        f"max {m['max_error_m'] * 100:.2f} cm; motor force max {m['max_force_N']:.1f} N"
    )
    print(
        f"  final region {m['final_region']}, final speed {m['final_speed_m_s']:.4f} m/s; "
        "θ̂ (m_x m_y b_x b_y) "
        + " ".join(f"{v:.3g}" for v in m["theta_hat_final"])
        + " (true "
        + " ".join(f"{v:.3g}" for v in m["theta_true"])
        + ")"
    )
    return 0


def _print_summary(m: dict[str, Any]) -> None:
    tf = m["time_fraction"]
    sf = m["sector_fraction"]
    r = m["radii_m"]
    print(f"scenario {m['scenario']}: {m['duration_s']:.1f} s simulated")
    print(
        f"  radii: a_h {r['a_h']:.3f}  a_i {r['a_i']:.3f}  a_r {r['a_r']:.3f}  a_t {r['a_t']:.3f} m"
    )
    print("  time per region: " + "  ".join(f"{k} {v * 100:.1f}%" for k, v in tf.items()))
    print(
        f"  error to the desired point: RMS {m['rms_error_m'] * 100:.2f} cm, "
        f"max {m['max_error_m'] * 100:.2f} cm"
    )
    print(
        f"  human force max {m['max_human_force_N']:.1f} N; restoring force max "
        f"{m['max_restoring_force_N']:.1f} N; "
        f"torque max {m['max_torque_Nm']:.2f} N·m"
    )
    print("  human force by sector: " + "  ".join(f"{k} {v * 100:.1f}%" for k, v in sf.items()))
    print(
        f"  final region {m['final_region']}, final speed {m['final_speed_m_s']:.4f} m/s, "
        f"stop: {m['stop_reason']}"
    )
    vdot = m["max_vdot_free_W"]
    print(
        f"  guard fired {m['guard_count']}×; largest V̇ with f_h = 0: "
        + ("n/a (the patient always pushes)" if vdot is None else f"{vdot:.3g} W")
    )
    if "plot" in m:
        print(f"  plot written to {m['plot']}")


#: The repository checkout holding ``benchmarks/`` (beside ``controller/`` in a clone).
REPOSITORY = Path(__file__).resolve().parents[1]


def run_benchmark(module: str, argv: Sequence[str]) -> int:
    """Run ``python -m benchmarks.<module> argv`` as its own process from the repository
    checkout (the benchmarks are not installed with the product) in this directory, with
    this interpreter; its exit status. A clear refusal (exit 2) without a checkout."""
    if not (REPOSITORY / "benchmarks" / f"{module}.py").is_file():
        print(
            f"rehab: needs the repository checkout (benchmarks/{module}.py is not installed "
            "with the package): run it from the repository, e.g. `uv run rehab …`",
            file=sys.stderr,
        )
        return 2
    path = os.pathsep.join(p for p in (str(REPOSITORY), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": path}
    return subprocess.call([sys.executable, "-m", f"benchmarks.{module}", *argv], env=env)


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.tls:  # the bus's TLS + ACL against plain TCP (benchmarks/tls_bench.py)
        return run_benchmark("tls_bench", ["--json"] if args.json else [])
    if args.hardware:  # the loop on a rig file's devices (the HIL bench's, simulated)
        from controller.runtime.bench import bench_hardware

        seconds = min(args.runtime_seconds, 120.0) or 20.0
        figures = bench_hardware(args.hardware, seconds, simulate=args.simulate_hardware)
        if args.json:
            print(json.dumps(figures))
        else:
            for key, value in figures.items():
                text = f"{value:12.3f}" if isinstance(value, float) else f" {value}"
                print(f"{key:36s}{text}")
        return 0
    from controller.bench import run_all

    figures = run_all(runtime_seconds=args.runtime_seconds)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:28s} {value:12.3f}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from controller.sim.metrics import metrics
    from controller.sim.plot import plot_run
    from controller.sim.scenarios import SCENARIOS, run_scenario

    out_dir = Path(args.out)
    print(
        "rehab demo: a simulated 2-link rig runs the paper's three tests "
        f"on the clinical preset (a = {SIM_DEFAULT.a:g} 1/m², "
        f"k1 = {SIM_DEFAULT.k1:g} N/m)\n"
    )
    for name in ("assistive", "perpendicular", "spike"):
        print(f"{name}: {SCENARIOS[name].description}")
        result = run_scenario(name)
        summary = metrics(result)
        summary["plot"] = str(plot_run(result, out_dir / f"{name}.png"))
        _print_summary(summary)
        print()
    return 0


def _watchdog_seconds(text: str) -> float:
    """``--watchdog``: a finite number of seconds in [0.01, 5]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not 0.01 <= value <= 5.0:  # NaN fails too
        raise argparse.ArgumentTypeError(f"{text} s is outside 0.01–5 s")
    return value


def _cmd_controller(args: argparse.Namespace) -> int:
    import contextlib
    import signal
    import threading

    from controller.runtime.node import (
        RigNode,
        default_law,
        default_limits,
        simulated_rig,
        simulated_xy_rig,
    )

    if args.sim == bool(args.hardware):
        print(
            "rehab controller: choose --sim (the simulated rig) or --hardware FILE (a rig "
            "file; add --simulate-hardware for the HIL bench's simulated devices)",
            file=sys.stderr,
        )
        return 2
    if args.hardware and args.kinematics is not None:
        print(
            "rehab controller: --kinematics is for --sim; a rig file states its own",
            file=sys.stderr,
        )
        return 2
    setup = None
    rig: Any
    if args.hardware:
        from controller.hardware.rigfile import load_rig_file
        from controller.hardware.run import open_hardware, runtime_limits

        rig_file = load_rig_file(args.hardware)
        if args.rig is not None and args.rig != rig_file.rig.id:
            print(
                f"rehab controller: --rig {args.rig} but {args.hardware} describes rig "
                f"{rig_file.rig.id}",
                file=sys.stderr,
            )
            return 2
        args.rig = rig_file.rig.id
        args.rate = rig_file.rate_hz
        try:
            setup = open_hardware(
                rig_file,
                simulate=args.simulate_hardware,
                process=True,  # the bench's drives in a process of their own, as hardware
                patient=args.patient,
                seed=args.seed,
                home=args.home,
                stale_ticks=args.stale_ticks,
            )
        except (RuntimeError, OSError) as exc:
            print(f"rehab controller: {exc}", file=sys.stderr)
            return 2
        rig = setup.rig
        limits = runtime_limits(
            setup.rig_file,
            link_policy=args.link_policy,
            link_grace_s=args.link_grace,
            overrun_streak=args.overrun_streak,
            start_needs_config=True,
        )
    else:
        args.rig = args.rig or "rig-1"
        make_rig = simulated_xy_rig if args.kinematics == "xy" else simulated_rig
        rig = make_rig(args.patient, seed=args.seed, rate_hz=args.rate)
        limits = default_limits(
            rig,
            link_policy=args.link_policy,
            link_grace_s=args.link_grace,
            overrun_streak=args.overrun_streak,
            watchdog_s=args.watchdog,
            start_needs_config=True,  # a start only for the session the server configured
        )
    # the clinical preset with a 3 cm free region, for the rig's kinematics
    params = default_law(rig).replace(**_law_overrides(args))
    listen = [args.listen] if args.listen else []
    connect = [args.connect] if args.connect else []
    if not listen and not connect:
        listen = ["tcp/127.0.0.1:7447"]
    identity, acl_rigs = _bus_identity(args, args.rig)
    node = RigNode(
        args.rig,
        rig,
        params=params,
        limits=limits,
        rate_hz=args.rate,
        mode=args.mode,
        listen=listen,
        connect=connect,
        journal_dir=Path(args.journal) / args.rig,
        identity=identity,
        acl_rigs=acl_rigs,
        loop_options={"switch_hold_s": 0.0} if setup is not None and setup.simulated else None,
    )
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        node.start()
    except RuntimeError as exc:  # the rig refuses power (not homed, a device fault)
        with contextlib.suppress(Exception):
            node.stop()
        if setup is not None:
            setup.close()
        print(f"rehab controller: {exc}", file=sys.stderr)
        return 2
    kind = (
        f"simulated {'XY gantry' if args.kinematics == 'xy' else '2-link arm'}, "
        f"patient {args.patient}"
        if setup is None
        else f"hardware {args.hardware}"
        + (f" (HIL bench, patient {args.patient})" if args.simulate_hardware else "")
    )
    with contextlib.ExitStack() as stack:
        if setup is not None:
            stack.callback(setup.close)
        stack.callback(node.stop)  # first: the loop stops before the devices close
        print(
            f"rig {args.rig}: {kind}, {args.rate:g} Hz, "
            f"zenoh {args.mode} listen={listen} connect={connect}, "
            f"{'mutual TLS + ACL' if identity else 'plain TCP (demo mode)'}",
            flush=True,
        )
        while not done.wait(5.0):
            core = node.core
            summary = node.loop.stats.summary()
            print(
                f"  {core.state.value:8s} seq {core.seq:9d}  session {core.session_id or '-':12s}"
                f" jitter p99 {summary['jitter_p99_us']:.0f} µs  overruns "
                f"{node.loop.stats.overruns}"
                + (f"  rig {setup.driver.state.value}" if setup is not None else ""),
                flush=True,
            )
    return 0


def _cmd_rig_check(args: argparse.Namespace) -> int:
    from controller.hardware.check import check

    code, text = check(args.file)
    print(text, file=sys.stdout if code == 0 else sys.stderr)
    return code


def _bus_identity(args: argparse.Namespace, name: str) -> tuple[Any, Any]:
    """The bus certificate of ``name`` from ``--pki`` (or ``REHAB_PKI_DIR``) and the ACL's rig
    list; plain TCP only with ``REHAB_DEMO=1`` (controller.protocol.transport)."""
    import os

    from controller.protocol.transport import require_identity

    demo = os.environ.get("REHAB_DEMO", "").lower() in ("1", "true", "yes")
    return require_identity(args.pki or os.environ.get("REHAB_PKI_DIR"), name, demo=demo)


def _cmd_router(args: argparse.Namespace) -> int:
    import signal
    import threading

    import zenoh

    from controller.runtime.link import zenoh_config

    identity, acl_rigs = _bus_identity(args, "router")
    # Zenoh's own log (Rust tracing): RUST_LOG when set (ACL decisions at trace level, see
    # docs/deploy.md), else its warnings (refused TLS handshakes).
    zenoh.init_log_from_env_or("warn")
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with zenoh.open(zenoh_config("router", listen=args.listen, identity=identity, rigs=acl_rigs)):
        security = f"mutual TLS, ACL for rigs {acl_rigs}" if identity else "plain TCP (demo mode)"
        print(f"zenoh router listening on {', '.join(args.listen)}, {security}", flush=True)
        done.wait()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rehab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("regions", help="region radii for given law parameters")
    _law_arguments(p, a_h_default=0.0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_regions)

    p = sub.add_parser("sim", help="simulate a scenario on the 2-link rig or the XY gantry")
    p.add_argument(
        "--scenario",
        required=True,
        help="assistive, parallel, perpendicular, spike, "
        "passive, intent, tremor, spasticity, fatigue, conflicting; or paper-i, paper-ii, "
        "paper-iii: the paper's test in the ideal and the realistic plant, side by side",
    )
    _law_arguments(p, a_h_default=None)
    p.add_argument("--duration", type=float, default=None, help="seconds (default per scenario)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--kinematics",
        choices=("two-link", "xy"),
        default="two-link",
        help="the simulated rig: the 2-link arm (default) or the XY gantry (general law)",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--plot", type=str, default=None, help="write a PNG of the run here")
    p.set_defaults(func=_cmd_sim)

    p = sub.add_parser("bench", help="measure the law, the simulator and the runtime")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--runtime-seconds",
        type=float,
        default=60.0,
        help="length of the streaming loop run (0 skips it)",
    )
    p.add_argument(
        "--tls",
        action="store_true",
        help="instead: Zenoh throughput and latency over mutual TLS + ACL against plain TCP",
    )
    p.add_argument(
        "--hardware",
        default=None,
        help="instead: the loop on this rig file's devices, beside the simulated rig "
        "(--runtime-seconds each, at most 120)",
    )
    p.add_argument(
        "--simulate-hardware",
        action="store_true",
        help="with --hardware: the HIL bench's simulated drives and force sensor",
    )
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("controller", help="run one rig's controller and stream it over Zenoh")
    p.add_argument("--rig", default=None, help="rig id (A-Z a-z 0-9 _ . -; default rig-1)")
    p.add_argument("--sim", action="store_true", help="drive the simulated rig")
    p.add_argument(
        "--kinematics",
        choices=("two-link", "xy"),
        default=None,
        help="with --sim: the simulated 2-link arm (default) or XY gantry",
    )
    p.add_argument("--hardware", default=None, help="drive the rig of this rig file (TOML)")
    p.add_argument(
        "--simulate-hardware",
        action="store_true",
        help="with --hardware: the HIL bench's simulated drives and force sensor",
    )
    p.add_argument(
        "--home",
        action="store_true",
        help="with --hardware: run the drives' homing first (the robot moves: hold it clear)",
    )
    p.add_argument(
        "--stale-ticks",
        type=int,
        default=None,
        choices=range(1, 201),
        metavar="N",
        help="with --hardware: ticks without a new force or drive reading before a fault "
        "(default the rig file's; the HIL bench on a shared desktop may need more)",
    )
    p.add_argument("--patient", default="passive", help="simulated patient model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=1000.0, help="control rate, Hz (100–4000)")
    _law_arguments(p, a_h_default=None)
    p.add_argument("--mode", choices=("peer", "client"), default="peer")
    p.add_argument("--listen", default=None, help="zenoh endpoint to listen on")
    p.add_argument("--connect", default=None, help="zenoh endpoint to connect to (a router)")
    p.add_argument("--journal", default="var/journal", help="folder for session journals")
    p.add_argument(
        "--link-policy",
        choices=("stop", "continue"),
        default="stop",
        help="what a running session does when the server disappears",
    )
    p.add_argument(
        "--overrun-streak",
        type=int,
        default=10,
        help="consecutive overrun periods that fault the rig",
    )
    p.add_argument(
        "--watchdog",
        type=_watchdog_seconds,
        default=0.25,
        help="seconds without a control tick before the watchdog removes motor power "
        "(0.01–5 s; a simulated rig on a shared desktop may need more than the default)",
    )
    p.add_argument(
        "--link-grace",
        type=float,
        default=10.0,
        help="seconds without the server before the link policy acts",
    )
    p.add_argument(
        "--pki",
        default=None,
        help="folder with this process's bus certificate (rehab pki; default REHAB_PKI_DIR); "
        "required unless REHAB_DEMO=1",
    )
    p.set_defaults(func=_cmd_controller)

    p = sub.add_parser("rig", help="rig files: check one without power")
    rig_sub = p.add_subparsers(dest="rig_command", required=True)
    q = rig_sub.add_parser("check", help="validate a rig file and print what it configures")
    q.add_argument("file", help="the rig file (TOML)")
    q.set_defaults(func=_cmd_rig_check)

    p = sub.add_parser("router", help="run a Zenoh router (stands in for zenohd)")
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--pki",
        default=None,
        help="folder with this process's bus certificate (rehab pki; default REHAB_PKI_DIR); "
        "required unless REHAB_DEMO=1",
    )
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("demo", help="run the product on this machine with a simulated rig")
    p.add_argument("--out", default="var/demo", help="folder for the plots")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is _cmd_router and not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]
    try:
        code: int = args.func(args)
    except (ParameterError, ValueError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"rehab {args.command}: {message}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    raise SystemExit(main())
