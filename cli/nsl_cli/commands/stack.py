"""`nsl stack up|demo|router`: several stages at once as supervised processes, and a Zenoh router."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

from ..options import Connect, Listen, LogLevel, ZenohConfigFile, ZenohOverride, fail, setup_logging, zenoh_options

stack_app = typer.Typer(help="Several stages at once: a deployment profile, the demo, a Zenoh router.",
                        no_args_is_help=True)


@stack_app.command("up")
def up(
    profile: Annotated[str, typer.Option("--profile", "-p", help="all, edge, ground, or a profile YAML file")] = "all",
    only: Annotated[list[str] | None, typer.Option("--only", help="start only these stages (repeatable)")] = None,
    port_offset: Annotated[int | None, typer.Option(help="add this to every port of the profile (a second deployment on this host)")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="NAME=VALUE: a variable of the profile (its vars:), e.g. camera=0, vehicle_addr=10.0.0.5; also NSL_NAME in the environment (repeatable)")] = None,
    log_level: LogLevel = "info",
    record: Annotated[Path | None, typer.Option("--record", help="also record the run for `nsl replay run DIR`"
                                                " (frames, missions, rule sets, decisions; a recorder process)")] = None,
) -> None:
    """Start a profile's stages as separate processes; restart crashed ones; Ctrl-C stops all."""
    from nsl_runtime.profiles import ProfileError, load_profile, parse_sets
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.supervisor import Supervisor

    setup_logging(log_level)
    from nsl_schemas.dataflow import pipeline

    unknown = sorted(set(only or ()) - set(pipeline().start_order))
    if unknown:
        raise fail(f"--only {unknown[0]}: no such stage; known: {', '.join(pipeline().start_order)}")
    try:
        prof = load_profile(profile, sets=parse_sets(set_))
        if port_offset is not None:
            prof.port_offset = port_offset
        specs = prof.children(only=set(only) if only else None)
    except ProfileError as exc:
        raise fail(str(exc)) from None
    if not specs:
        raise fail(f"profile {prof.name} has none of the stages {only}")
    if record is not None:  # started first, so it hears the first frame (docs/DESIGN.md#evaluation)
        specs.insert(0, recorder_spec(specs, prof.vehicle, record))
    typer.echo("\n".join(describe(prof, only)))
    sup = Supervisor(specs, on_event=lambda text: typer.echo(f"[up] {text}"))
    with stop_on_signals() as stop:
        stop_thread_bridge(stop, sup)
        raise typer.Exit(sup.run())


@stack_app.command("demo")
def demo(
    source: Annotated[str, typer.Option(help="camera source; default a simulated SIL scenario")] = "sim://sil/12",
    frames: Annotated[int, typer.Option(min=1, help="frames to run (with the script: at least, until its steps show in the proposals)")] = 24,
    save: Annotated[Path, typer.Option(help="Rerun recording the ground station writes")] = Path("out/demo.rrd"),
    log_level: Annotated[str, typer.Option(help="log level of the stages")] = "warning",
    script: Annotated[bool, typer.Option(help="while it runs, act as the operator: switch missions, ask why-not, hot-swap rules")] = True,
    port_offset: Annotated[int, typer.Option(help="add this to every port of the profile (beside another deployment)")] = 0,
) -> None:
    """Start every stage (profile `all`), feed FRAMES frames, record the ground station's view; on the
    way, as an operator would: switch to an emergency mission, ask why not the runner-up, deploy a
    changed rule set (taken) and a broken one (refused, the old set keeps running), pick a rescue
    target, switch back to safe. Each step prints the command it stands for and the answer; the
    run then goes on until its last change shows in the proposals (the camera's sequence is made
    long enough), and the operator ends it."""
    from nsl_runtime.profiles import ProfileError, load_profile
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.supervisor import Supervisor

    setup_logging(log_level)
    try:
        save.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fail(f"cannot create {save.parent}: {exc}") from None
    try:
        prof = load_profile("all")
        prof.port_offset = port_offset
    except ProfileError as exc:
        raise fail(str(exc)) from None
    # With the script the operator ends the run once its steps show (they take wall time, frames go
    # on meanwhile); the camera's sequence leaves it room.
    length = max(3 * frames, frames + 60) if script else frames
    if source.startswith("sim://") and "frames=" not in source:
        source += ("&" if "?" in source else "?") + f"frames={length}"  # one scenario sequence of that length
    from nsl_schemas.dataflow import pipeline

    # The camera waits for every other stage of the dataflow that the profile starts.
    in_profile = {s.name for s in prof.stages}
    stages = [s for s in pipeline().stage_names if s != "camera" and s in in_profile]
    extra = {
        "camera": ["--source", source, "--lockstep", "--max-frames", str(length), "--no-loop",
                   *[a for s in stages for a in ("--wait-for", s)], "--log-level", log_level],
        # --duration is the safety net should a source end early or a stage never come up.
        "ground": ["--save", str(save), "--headless", "--duration", str(120 + 30 * length),
                   *([] if script else ["--max-frames", str(frames)])],
    }
    for s in stages:
        extra[s] = ["--log-level", log_level]
    try:
        specs = prof.children(extra=extra)
    except ProfileError as exc:
        raise fail(str(exc)) from None
    for spec in specs:
        if spec.name == "ground":
            spec.ends_run = True
    typer.echo(f"demo: {len(specs)} processes on loopback (profile all), {frames} frames from {source}")
    sup = Supervisor(specs, on_event=lambda text: typer.echo(f"[demo] {text}", err=True))
    operator = None
    if script:
        endpoints = [prof.endpoint(s.listen) for s in prof.stages if s.listen]
        steps = demo_steps(frames, save.parent / "demo-rules", prof.vehicle, endpoints)
        operator = DemoOperator(prof.vehicle, endpoints, steps, sup.stop, min_frames=frames,
                                source_done=lambda: sup.health().get("camera") == "finished")
        operator.start()
    with stop_on_signals() as stop:
        stop_thread_bridge(stop, sup)
        code = sup.run()
    if operator is not None:
        operator.finish()
        for line in operator.summary():
            typer.echo(line)
    if save.exists():
        typer.echo(f"recording: {save}  (open it with: rerun {save})")
    raise typer.Exit(code)


@dataclass
class DemoStep:
    """One operator action of the demo: run once a proposal for frame `at_frame` (or later) is seen.

    `act(session, latest_proposal)` does what `command` does and returns the lines to print."""

    at_frame: int
    command: str
    act: Callable[[Any, Any], list[str]]


def demo_steps(frames: int, rules_dir: Path, vehicle: str, endpoints: list[str]) -> list[DemoStep]:
    """The demo's operator script, spread over `frames` (rule variants are written to `rules_dir`);
    `endpoints`: where the rule deployments connect (the stages' listen endpoints).

    A step whose command is not in this installation says so instead of running."""
    def at(i: int) -> int:
        return max(1, round(frames * (i + 1) / 8))

    steps = [
        DemoStep(at(0), "nsl mission set emergency", lambda s, p: _mission(s, vehicle, "emergency")),
        DemoStep(at(1), "nsl site why-not RUNNER_UP", lambda s, p: _why_not(s, vehicle, p)),
    ]
    try:
        variant, broken = _rule_variants(rules_dir)
    except (ImportError, OSError, ValueError) as exc:
        steps.append(DemoStep(at(2), "nsl rules deploy", lambda s, p, e=exc: [f"skipped: no rule set to deploy ({e})"]))
    else:
        steps += [
            DemoStep(at(2), f"nsl rules deploy {variant}", lambda s, p: _deploy(endpoints, vehicle, variant, vet=True)),
            DemoStep(at(3), f"(sent without the local check) nsl rules deploy {broken}",
                     lambda s, p: _deploy(endpoints, vehicle, broken, vet=False)),
        ]
    steps += [
        DemoStep(at(4), "nsl mission set rescue --target-px X,Y", lambda s, p: _mission(s, vehicle, "rescue", p)),
        DemoStep(at(5), "nsl mission set safe", lambda s, p: _mission(s, vehicle, "safe")),
    ]
    return steps


def _rule_variants(rules_dir: Path) -> tuple[Path, Path]:
    """Two variants of the shipped rule set: a stricter minimum area (passes the fixture suite) and
    one with none at all (fails it: small regions become landable), for the demo's hot swaps."""
    from nsl_reasoner.bridge import load_rules

    text, _ = load_rules()
    line = "rel min_area_m2(13)"
    if line not in text:
        raise ValueError(f"the shipped rule set has no `{line}` to vary")
    rules_dir.mkdir(parents=True, exist_ok=True)
    variant, broken = rules_dir / "landing-min-area-20.scl", rules_dir / "landing-min-area-0.scl"
    variant.write_text(text.replace(line, "rel min_area_m2(20)"), encoding="utf-8")
    broken.write_text(text.replace(line, "rel min_area_m2(0)"), encoding="utf-8")
    return variant, broken


def _mission(session, vehicle: str, mode: str, proposal=None) -> list[str]:
    try:
        from nsl_runtime.ranker_client import RankerClientError, set_mission

        from .mission import describe_status
    except ImportError as exc:
        return [f"skipped: mission control is not in this installation ({exc})"]
    px, said = None, []
    if mode == "rescue" and proposal is not None and proposal.touchdown_px is not None:
        px = (float(proposal.touchdown_px[0]), float(proposal.touchdown_px[1]))
        said = [f"(X,Y = {px[0]:.0f},{px[1]:.0f}: the touchdown point of frame {proposal.frame_id}, picked as the target)"]
    try:
        return said + describe_status(set_mission(session, vehicle, mode, target_px=px, timeout_s=10.0))
    except RankerClientError as exc:
        return [f"error: {exc}"]


def _why_not(session, vehicle: str, proposal) -> list[str]:
    try:
        from nsl_runtime.ranker_client import RankerClientError, ask_why
    except ImportError as exc:
        return [f"skipped: why / why-not is not in this installation ({exc})"]
    others = [c.region_id for c in proposal.candidates if c.region_id != proposal.region_id]
    if not others:
        return [f"frame {proposal.frame_id}: no runner-up candidate to ask about"]
    try:
        answer = ask_why(session, vehicle, others[0], "why_not", timeout_s=10.0)
    except RankerClientError as exc:
        return [f"error: {exc}"]
    return [f"(RUNNER_UP = region {others[0]}, frame {proposal.frame_id})", *answer.lines]


def _deploy(endpoints: list[str], vehicle: str, path: Path, vet: bool) -> list[str]:
    try:
        from nsl_reasoner.hotswap import RulesRefused, vet_isolated
        from nsl_rulebench.deploy import send_rules
        from nsl_runtime import ZenohOptions
    except ImportError as exc:
        return [f"skipped: rule hot swap is not in this installation ({exc})"]
    text = path.read_text(encoding="utf-8")
    lines = []
    if vet:  # what `nsl rules deploy` checks before anything is sent
        try:
            v = vet_isolated(path.name, text)  # as `nsl rules deploy`: what the reasoner runs, with its limits
        except RulesRefused as exc:
            return [f"not sent: {path.name} would be refused ({exc.kind}): {exc}"]
        lines.append(f"{v.identity}: compiles, lint clean, {v.cases}/{v.cases} fixture cases pass")
    try:
        # The reasoner vets the set in a child process of its own before it answers: give it time.
        res = send_rules(ZenohOptions(mode="peer", connect=endpoints), vehicle, path.name, text, timeout_s=60.0)
    except ConnectionError as exc:
        return [f"error: {exc}"]
    for r in res.replies:
        lines.append(f"reasoner of {r.vehicle}: took {r.rules} ({r.reason})" if r.accepted else
                     f"reasoner of {r.vehicle}: REFUSED ({r.kind}): {r.reason}; still running {r.rules}")
    return lines + res.errors + ([] if res.replies or res.errors else ["no reasoner answered"])


class DemoOperator(threading.Thread):
    """Plays the demo's operator over its own Zenoh peer session: runs each step once its frame
    has been ranked, notes every proposal's mission and rule set for the closing summary, and ends
    the run (`run_stop`) once `min_frames` are ranked and `tail` more after its last step, or when
    no proposal came for `stall_s`. A step waits for its frame and for `tail` frames after the one before."""

    def __init__(self, vehicle: str, endpoints: list[str], steps: list[DemoStep], run_stop: threading.Event,
                 min_frames: int = 1, tail: int = 3, stall_s: float = 60.0,
                 source_done: Callable[[], bool] = lambda: False) -> None:
        super().__init__(name="demo-operator", daemon=True)
        self.vehicle, self.endpoints, self.steps, self.run_stop = vehicle, endpoints, steps, run_stop
        self.min_frames, self.tail, self.stall_s, self.source_done = min_frames, tail, stall_s, source_done
        self.latest = None
        self.seen: dict[int, tuple[str, str, str]] = {}  # frame -> (mission, status, rules)
        self.done: list[DemoStep] = []
        self.failure = ""
        self._cond = threading.Condition()
        self._quit = threading.Event()

    def run(self) -> None:
        from nsl_runtime import ZenohOptions, zenoh_config
        from nsl_runtime.supervisor import tcp_listening
        from nsl_runtime.zconfig import open_session
        from nsl_schemas import Keys, SchemaError, decode
        from nsl_schemas.messages import Proposal

        ports = [int(e.rsplit(":", 1)[1]) for e in self.endpoints]
        while not all(tcp_listening(p) for p in ports):  # connect once every stage listens
            if self._quit.wait(0.1) or self.run_stop.is_set():
                return

        def on_proposal(sample) -> None:
            try:
                p = decode(sample.payload.to_bytes())
            except SchemaError:
                return
            if not isinstance(p, Proposal):
                return
            with self._cond:
                self.latest = p
                self.seen[p.frame_id] = (p.mission, p.status, p.rules)
                self._cond.notify_all()

        try:
            with open_session(zenoh_config(ZenohOptions(mode="peer", connect=self.endpoints))) as session:
                sub = session.declare_subscriber(Keys(self.vehicle).proposal, on_proposal)
                after = -self.tail
                for step in self.steps:
                    # Its frame, and room after the last step, so that each change shows on its own.
                    latest = self._wait_for_frame(max(step.at_frame, after + self.tail))
                    if latest is None:
                        break
                    lines = step.act(session, latest)
                    typer.echo(f"[demo] frame {latest.frame_id}: $ {step.command}")
                    for line in lines:
                        typer.echo(f"[demo]   {line}")
                    self.done.append(step)
                    after = self.latest.frame_id
                # Every change must show in proposals ranked after it: a few more frames, then the end.
                last = self.latest.frame_id if self.latest is not None else 0
                if self._wait_for_frame(max(self.min_frames - 1, last + self.tail)) is not None:
                    self.run_stop.set()
                self._quit.wait()  # keep noting proposals until the run has ended
                sub.undeclare()
        except Exception as exc:  # the demo's run goes on without its operator; the summary says why
            self.failure = f"{type(exc).__name__}: {exc}"

    def _wait_for_frame(self, frame_id: int):
        """The latest proposal once one for `frame_id` or later is in; None if the run ends or stalls."""
        import time

        with self._cond:
            since, seen = time.monotonic(), len(self.seen)
            while self.latest is None or self.latest.frame_id < frame_id:
                if self._quit.is_set() or self.run_stop.is_set():
                    return None
                if len(self.seen) != seen:
                    since, seen = time.monotonic(), len(self.seen)
                elif time.monotonic() - since > (5.0 if self.source_done() else self.stall_s):
                    why = "the camera's sequence ended" if self.source_done() else f"no proposal for {self.stall_s:.0f} s"
                    self.failure = f"{why} while waiting for frame {frame_id}"
                    self.run_stop.set()
                    return None
                self._cond.wait(0.2)
            return self.latest

    def finish(self) -> None:
        self._quit.set()
        with self._cond:
            self._cond.notify_all()
        self.join(10)

    def summary(self) -> list[str]:
        """Which mission and rule set each run of frames was ranked under, and the steps not reached."""
        lines = ["demo: missions and rule sets by frame (from the proposals):"]
        runs: list[list] = []
        for fid in sorted(self.seen):
            mission, _, rules = self.seen[fid]
            if runs and runs[-1][2:] == [mission, rules]:
                runs[-1][1] = fid
            else:
                runs.append([fid, fid, mission, rules])
        lines += [f"  frames {a}-{b}: mission {m}, rules {r or '?'}" for a, b, m, r in runs]
        missed = [s.command for s in self.steps if s not in self.done]
        if missed:
            lines.append(f"demo: not reached before the run ended: {'; '.join(missed)}")
        if self.failure:
            lines.append(f"demo: the operator script stopped: {self.failure}")
        return lines


@stack_app.command("show")
def show(
    vehicle: Annotated[str, typer.Option("--vehicle", help="Vehicle id the keys are shown for")] = "uav0",
    definition: Annotated[Path | None, typer.Option("--definition", help="Another pipeline definition to check and show")] = None,
) -> None:
    """The pipeline definition: stages in dataflow order with their keys, queues and liveliness needs."""
    from nsl_schemas.dataflow import DataflowError, load_dataflow

    try:
        flow = load_dataflow(definition)
        lines = [f"pipeline definition {flow.path}", f"start order: {' -> '.join(flow.start_order)}", ""]
        for st in flow.stages:
            inp = f"{st.input_key(vehicle)} (queue {st.queue})" if st.input else "-"
            lines.append(f"{st.name:<10} in  {inp}")
            lines.append(f"{'':<10} out {', '.join(st.output_keys(vehicle)) or '-'}")
            if st.reads:
                lines.append(f"{'':<10} reads {', '.join(st.read_keys(vehicle))}")
            if st.requires:
                lines.append(f"{'':<10} requires alive: {', '.join(st.requires)}")
            lines.append(f"{'':<10} started as: nsl {' '.join(st.run)}{'  (in-process core)' if st.inprocess else ''}")
        for p in flow.processes:
            lines.append(f"{p.name:<10} (process) started as: nsl {' '.join(p.run)}")
    except (DataflowError, ValueError) as exc:
        raise fail(str(exc)) from None
    typer.echo("\n".join(lines))


def recorder_spec(specs: list, vehicle: str, folder: Path):
    """`nsl replay record FOLDER` as one more child, on the Zenoh options of the profile's first stage
    (its --mode, --connect, --zenoh-config, --cfg; not its --listen): it reads what that stage reads.
    Never the router's: its config is a router's, listening where the router does."""
    from nsl_runtime.supervisor import ChildSpec

    argv = next((s.argv for s in specs if s.name != "router"), specs[0].argv)
    head = argv[argv.index("nsl_cli.main") - 2:argv.index("nsl_cli.main") + 1]  # python -m nsl_cli.main, not a taskset
    zopts = ("--mode", "--connect", "--zenoh-config", "--cfg")
    flags = [f for i in range(1, len(argv)) if argv[i - 1] in zopts for f in (argv[i - 1], argv[i])]
    return ChildSpec("recorder", [*head, "replay", "record", str(folder), "--force", "--vehicle", vehicle, *flags],
                     restart=False)


def describe(prof, only: list[str] | None = None) -> list[str]:
    """What `nsl stack up` prints first: the profile, its variables, how its links are protected,
    and where each stage runs (the router's line: every endpoint it listens on)."""
    lines = [f"profile {prof.name} ({prof.path}): vehicle {prof.vehicle}, zenoh {prof.mode}"
             + (f" via router {prof.endpoint(prof.router)}" if prof.mode == "client" else "")
             + (f", ports +{prof.port_offset}" if prof.port_offset else "")]
    for v in prof.variables:
        how = "default" if v.origin == "default" else f"from {v.origin}"
        value = v.value or '""'  # an empty value (the edge profile's hosts) still shows
        lines.append(f"  var {v.name} = {value}  ({how}; --set {v.name}=... or {v.env})")
    lines.append(f"  security: {prof.security()}")
    from nsl_runtime.provision import host_identity
    from nsl_runtime.replica import numbered_replica_id

    hosted = {n: g for g in prof.hosts for n in g}
    for s in prof.stages:
        group = hosted.get(s.name)
        if only and s.name not in only and not (group and set(group) & set(only)):
            continue
        if s.name == "router":
            where = "listens on " + ", ".join(prof.router_endpoints())
        elif s.listen:
            where = f"listens on {prof.endpoint(s.listen)}"
        else:
            where = f"client of {prof.endpoint(prof.router)}" if prof.mode == "client" else "peer"
        if group is not None:
            where += (f"; one process with {'+'.join(n for n in group if n != s.name)} (nsl stage host"
                      + (f", identity {host_identity(group)})" if prof.secrets is not None else ")"))
        if s.replicas is not None:
            cores = [f" on core {'+'.join(map(str, c))}" for c in s.cpus] if s.cpus else [""] * s.replicas
            where += f"; {s.replicas} replica{'s' if s.replicas > 1 else ''}, each frame to one: " + ", ".join(
                numbered_replica_id(i) + cores[i] for i in range(s.replicas))
        elif s.cpus:
            where += f"; on core {'+'.join(map(str, s.cpus[0]))}"
        lines.append(f"  {s.name:<10} {where}")
    return lines


def stop_thread_bridge(stop, sup) -> None:
    import threading

    threading.Thread(target=lambda: (stop.wait(), sup.stop.set()), daemon=True).start()


@stack_app.command("router")
def router(
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZenohConfigFile = None,
    cfg: ZenohOverride = None,
    log_level: LogLevel = "info",
) -> None:
    """Run a Zenoh router (Python API, mode "router"). For production use zenohd (deploy/README.md)."""
    from nsl_runtime import zenoh_config as build
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.zconfig import endpoints, open_session, security_summary

    setup_logging(log_level)
    # Loopback unless told otherwise: a router on every interface must be asked for by address.
    default = [] if zenoh_config is not None else ["tcp/127.0.0.1:7447"]
    opts = zenoh_options("router", connect, listen or default, zenoh_config, cfg)
    try:
        conf = build(opts)
        session = open_session(conf)
    except ValueError as exc:
        if "cannot assign requested address" in str(exc).lower():
            # The address is not on this machine, or not yet (a radio link still coming up at boot):
            # exit UNAVAILABLE so that `nsl stack up` waits for it instead of stopping the vehicle.
            from nsl_runtime.supervisor import UNAVAILABLE

            raise fail(f"{exc} (not an address of this machine, or its interface is not up yet)", UNAVAILABLE) from None
        raise fail(str(exc)) from None
    with stop_on_signals() as stop, session:
        typer.echo(f"zenoh router {session.zid()} listening on {', '.join(endpoints(conf, 'listen'))} "
                   f"({security_summary(conf)})")
        stop.wait()


def register(app: typer.Typer) -> None:
    app.add_typer(stack_app, name="stack")
