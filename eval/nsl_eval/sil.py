"""The SIL evaluation (docs/DESIGN.md#evaluation): every method on every scenario and run of a simulator suite.

    result = evaluate(SilConfig(suite="sil", runs=5, workers=2))
    result["methods"]["neurosymland"]  # {"safe", "land", "succ", "mod_median_px", "mod_p20_px", ...}

Per (scenario, run) the harness renders the approach (T frames, default 5), optionally perturbs the
RGB (`nsl_eval.perturb`), segments every frame *once* (perception="model": the shipped INT8
segmenter with one ONNX thread; perception="gt": the simulator's labels) and gives the same
segmentation to every method:

* `neurosymland`: the in-process pipeline (PSSG -> reasoner with `topkproofs` -> ranker) over the
  whole window, the final frame's proposal;
* `detfol`: the same pipeline with the DetFOL reasoner (facts thresholded at 0.5, `unit` provenance);
* `safe-mask`: SafeUAV-style, the final frame's segmentation only (`baselines.safe_mask`);
* `flow`: SegOpticalFlow-style, the last two RGB frames plus the final segmentation (`baselines.flow`).

Relief (slopes over 10 deg, steps): with perception="gt" the pipeline methods get the relief cue
from the simulator's height map (`nsl_sim.relief`, on the posteriors' 1/4 grid), which is what
ground truth means for relief; with the model, the segmenter's own relief output when its model has
one, else none (`SilConfig.relief=False` withholds the ground-truth cue, for comparisons).

Each method's touchdown pixel on the final frame is scored against the simulator's safe zone and
obstacle boundary (`nsl_eval.metrics`), and on the ground against the final frame's people, dogs
and relief (`near_living`, `terrain`). Scenarios are spread over `workers` processes, each with
its own stage objects; results are sorted by (scenario, run), so the output does not depend on the
number of workers or on scheduling. Everything but the "meta" block is deterministic for a given
model, suite and seed.
"""

from __future__ import annotations

import hashlib
import os
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from .machine import describe
from .metrics import GroundTruth, RunOutcome, score_run, summarize, summarize_by
from .perturb import PERTURBATIONS, perturb_rgb, perturb_stream

__all__ = ["METHODS", "PIPELINE_METHODS", "SilConfig", "SilError", "evaluate", "scenario_indices",
           "render", "run_methods", "Evaluator", "run_rule_sets", "RuleSetRun", "RuleSetRecord"]

METHODS: Final[tuple[str, ...]] = ("neurosymland", "detfol", "safe-mask", "flow")
PIPELINE_METHODS: Final[frozenset[str]] = frozenset({"neurosymland", "detfol"})
PERCEPTIONS: Final[tuple[str, ...]] = ("model", "gt")


class SilError(ValueError):
    """A configuration the evaluation cannot run (unknown method, suite, perturbation, bad counts)."""


@dataclass(frozen=True)
class SilConfig:
    """What to evaluate.

    scenarios: explicit scenario indices of the suite, or None for all of them.
    runs: runs (noise seeds) per scenario, run ids 0 .. runs-1.
    seed: seeds only the perturbations (the simulator is deterministic from (suite, index, run)).
    size: (H, W) px of the rendered frames.
    """

    suite: str = "sil"
    methods: tuple[str, ...] = METHODS
    scenarios: tuple[int, ...] | None = None
    runs: int = 5
    perception: str = "model"
    perturb: str = "none"
    strength: float = 1.0
    seed: int = 0
    frames: int = 5
    size: tuple[int, int] = (480, 640)
    mission: str = "safe"
    model_path: str | None = None
    workers: int = 2
    cache_dir: str | None = None  # rendered approaches kept here (see `render`); None renders every time
    missions_path: str | None = None  # ranker YAML merged over the shipped missions.yaml (RankerConfig.load)
    pssg: tuple[tuple[str, Any], ...] = ()  # PssgConfig fields to override, (name, value) pairs
    relief: bool = True  # perception="gt": feed the simulator's relief cue (False: class map only)

    def validate(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise SilError(f"unknown method(s) {', '.join(unknown) or '(none given)'}; known: {', '.join(METHODS)}")
        if len(set(self.methods)) != len(self.methods):
            raise SilError(f"methods listed twice: {', '.join(self.methods)}")
        if self.perception not in PERCEPTIONS:
            raise SilError(f"perception must be one of {', '.join(PERCEPTIONS)}, got {self.perception!r}")
        if self.perturb not in PERTURBATIONS:
            raise SilError(f"unknown perturbation {self.perturb!r}; known: {', '.join(PERTURBATIONS)}")
        if self.strength < 0:
            raise SilError(f"perturbation strength must be >= 0, got {self.strength}")
        if self.runs < 1:
            raise SilError(f"runs must be >= 1, got {self.runs}")
        if self.frames < 2 and "flow" in self.methods:
            raise SilError("the flow baseline needs at least 2 frames")
        if self.frames < 1:
            raise SilError(f"frames must be >= 1, got {self.frames}")
        if self.workers < 1:
            raise SilError(f"workers must be >= 1, got {self.workers}")
        self.ranker_config()
        self.pssg_config()

    def ranker_config(self) -> Any:
        """The pipeline methods' RankerConfig (None: the shipped one); SilError when the file is bad."""
        if self.missions_path is None:
            return None
        from nsl_ranker import ConfigError, RankerConfig

        try:
            return RankerConfig.load(self.missions_path)
        except ConfigError as exc:
            raise SilError(f"ranker configuration: {exc}") from None

    def pssg_config(self) -> Any:
        """The pipeline methods' PssgConfig with `pssg` applied (None: the default); SilError naming a bad field."""
        if not self.pssg:
            return None
        import dataclasses

        from nsl_pssg import PssgConfig

        names = {f.name for f in dataclasses.fields(PssgConfig)}
        unknown = [k for k, _ in self.pssg if k not in names]
        if unknown:
            raise SilError(f"unknown PSSG setting {unknown[0]!r}; known: {', '.join(sorted(names))}")
        try:
            return dataclasses.replace(PssgConfig(), **dict(self.pssg))
        except (TypeError, ValueError) as exc:
            raise SilError(f"PSSG setting: {exc}") from None


# ----------------------------------------------------------------------------------- simulator
def _sim():
    try:
        import nsl_sim
    except ImportError as exc:  # pragma: no cover - the package is a dependency
        raise SilError(f"the simulator package nsl_sim is not installed: {exc}") from None
    return nsl_sim


def suite_size(suite: str) -> int:
    """Number of scenarios in a bounded suite (`nsl_sim.SUITES`); SilError for unknown or unbounded ones."""
    suites = getattr(_sim(), "SUITES", None)
    if suites is None or suite not in suites:
        known = ", ".join(suites) if suites else "(none)"
        raise SilError(f"unknown suite {suite!r}; known: {known}")
    spec = suites[suite]
    n = spec if isinstance(spec, int) or spec is None else getattr(spec, "size", getattr(spec, "count", None))
    if n is None:
        raise SilError(f"suite {suite!r} is unbounded; pass explicit scenarios")
    return int(n)


def scenario_indices(suite: str, n: int | None = None, indices: Sequence[int] | None = None) -> tuple[int, ...]:
    """The scenarios to evaluate: explicit `indices`, else the first `n`, else all of the suite.

    The simulator cycles the terrain families with the index (`nsl_sim.family_of`), so the first
    9 k scenarios hold every family k times: `--scenario sil:0-8` covers each family once.
    """
    total = suite_size(suite)
    if indices is not None:
        bad = [i for i in indices if not 0 <= i < total]
        if bad:
            raise SilError(f"scenario index {bad[0]} is outside suite {suite!r} (0..{total - 1})")
        if not indices:
            raise SilError("no scenario index given")
        return tuple(dict.fromkeys(int(i) for i in indices))
    if n is None:
        return tuple(range(total))
    if n < 1:
        raise SilError(f"--scenarios must be >= 1, got {n}")
    return tuple(range(min(n, total)))


@dataclass
class CachedFrame:
    """What the harness reads from a simulator frame: rgb (H, W, 3) uint8, labels (H, W) uint8,
    intrinsics (px), altitude_m (m), body attitude roll / pitch / yaw (rad), the capture stamp (ns)
    and height (H, W) float32 m of the surface each pixel sees (for the relief ground truth)."""

    rgb: np.ndarray
    labels: np.ndarray
    intrinsics: Any
    altitude_m: float
    roll: float
    pitch: float
    yaw: float
    stamp_ns: int
    height: np.ndarray | None = None


@dataclass
class CachedScenario:
    """The parts of `nsl_sim.Scenario` the harness and the report use (final-frame ground truth)."""

    family: str
    frames: list[CachedFrame]
    safe_mask: np.ndarray
    obstacle_boundary: np.ndarray


def sim_version() -> str:
    """SHA-256 (16 hex digits) of the simulator's source: a cache entry is only valid for it."""
    root = Path(_sim().__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


_CACHE_FORMAT = 3  # bump when the stored fields change (3: per-frame height)


def _cache_path(cfg: SilConfig, index: int, run: int) -> Path:
    h, w = cfg.size
    return Path(cfg.cache_dir) / f"{sim_version()}-c{_CACHE_FORMAT}" / f"{cfg.suite}_{index:04d}_r{run}_f{cfg.frames}_{h}x{w}.npz"


def _load_cached(path: Path) -> CachedScenario | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            from nsl_schemas.messages import Intrinsics

            frames = []
            for k in range(int(z["n"])):
                fx, fy, cx, cy, w, h = z["intr"][k]
                roll, pitch, yaw = (float(v) for v in z["att"][k])
                frames.append(CachedFrame(z["rgb"][k], z["labels"][k],
                                          Intrinsics(fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy),
                                                     width=int(w), height=int(h)),
                                          float(z["alt"][k]), roll, pitch, yaw, int(z["stamp"][k]), z["height"][k]))
            return CachedScenario(str(z["family"]), frames, z["safe"].astype(bool), z["boundary"].astype(bool))
    except (OSError, KeyError, ValueError):
        return None


def _store_cached(path: Path, sc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fr = sc.frames
    intr = np.array([[f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy, f.intrinsics.width,
                      f.intrinsics.height] for f in fr], np.float64)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, n=len(fr), rgb=np.stack([f.rgb for f in fr]), labels=np.stack([f.labels for f in fr]), intr=intr,
             alt=np.array([f.altitude_m for f in fr], np.float64),
             att=np.array([[f.roll, f.pitch, f.yaw] for f in fr], np.float64),
             stamp=np.array([int(getattr(f, "stamp_ns", 0)) for f in fr], np.int64),
             height=np.stack([np.asarray(f.height, np.float32) for f in fr]),
             family=np.array(str(sc.family)), safe=np.asarray(sc.safe_mask, bool),
             boundary=np.asarray(sc.obstacle_boundary, bool))
    os.replace(tmp, path)  # atomic: two workers never see half a file


def render(cfg: SilConfig, index: int, run: int) -> tuple[Any, list[np.ndarray]]:
    """Renders one approach and returns (scenario, RGB frames after the configured perturbation).

    With `cfg.cache_dir`, the rendered approach is stored there under the simulator's source hash
    and read back next time (the simulator is deterministic, so this only saves time); the
    perturbation is applied after reading, so one cache serves every perturbation.
    """
    sc = None
    path = _cache_path(cfg, index, run) if cfg.cache_dir else None
    if path is not None and path.is_file():
        sc = _load_cached(path)
    if sc is None:
        sc = _sim().render_scenario(cfg.suite, index, run, frames=cfg.frames, size=tuple(cfg.size))
        if path is not None:
            _store_cached(path, sc)
    rgbs = []
    for k, f in enumerate(sc.frames):
        rgb = np.asarray(f.rgb, dtype=np.uint8)
        if cfg.perturb != "none":
            rgb = perturb_rgb(rgb, cfg.perturb, strength=cfg.strength,
                              rng=perturb_stream(cfg.seed, index, run, k, cfg.perturb))
        rgbs.append(rgb)
    return sc, rgbs


# ----------------------------------------------------------------------------------- methods
class _Replay:
    """Hands the pipeline the segmentations already computed for this run, one per `segment` call.

    Every method sees the same segmenter output, and the network runs once per frame, not once
    per method. The objects replayed are the real `nsl_segmenter.Segmentation`s.
    """

    def __init__(self) -> None:
        self._queue: list[Any] = []

    def load(self, segs: list[Any]) -> None:
        self._queue = list(segs)

    def segment(self, rgb: np.ndarray) -> Any:
        if not self._queue:
            raise RuntimeError("replay segmenter ran out of frames: the pipeline asked for more than were rendered")
        return self._queue.pop(0)


def _make_reasoner(method: str) -> Any:
    """The reasoner stage a pipeline method uses: topkproofs (neurosymland) or the DetFOL variant."""
    from nsl_reasoner.bridge import Reasoner

    if method == "detfol":
        make = getattr(Reasoner, "detfol", None)
        if make is not None:
            return make()
        return Reasoner(provenance="unit", deterministic=True)
    return Reasoner()


@dataclass
class RunRecord:
    """Everything one (scenario, run) produced: the outcome per method and timings (ms)."""

    index: int
    run: int
    family: str
    outcomes: list[RunOutcome]
    timings_ms: dict[str, float] = field(default_factory=dict)
    reasons: dict[str, list[str]] = field(default_factory=dict)


class Evaluator:
    """Per-process state: the segmenter and each pipeline method's reasoner (rules compiled once).

    Each run gets fresh PSSG and ranker state (a new `Pipeline` around the kept reasoner), so region
    ids and the multi-frame window never depend on which runs this process did before.
    """

    def __init__(self, cfg: SilConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self.segmenter = None
        if cfg.perception == "model":
            from nsl_segmenter import Segmenter

            self.segmenter = Segmenter(cfg.model_path, threads=1)
        self.reasoners = {m: _make_reasoner(m) for m in cfg.methods if m in PIPELINE_METHODS}
        self.ranker_cfg = cfg.ranker_config()
        self.pssg_cfg = cfg.pssg_config()

    def pipeline(self, method: str, replay: _Replay | None) -> Any:
        """A new pipeline for one run of a pipeline method."""
        from nsl_pipeline import Pipeline

        pssg = None
        if self.pssg_cfg is not None:
            from nsl_pssg import PssgBuilder

            pssg = PssgBuilder(self.pssg_cfg)
        return Pipeline(perception=self.cfg.perception, mission=self.cfg.mission, segmenter=replay,
                        reasoner=self.reasoners[method], ranker_config=self.ranker_cfg, pssg=pssg)

    def run(self, index: int, run: int) -> RunRecord:
        cfg = self.cfg
        t0 = time.perf_counter()
        sc, rgbs = render(cfg, index, run)
        t1 = time.perf_counter()
        timings = {"render": (t1 - t0) * 1e3}
        if cfg.perception == "model":
            segs = [self.segmenter.segment(rgb) for rgb in rgbs]
            labels = [s.labels for s in segs]
        else:
            segs = None
            labels = [np.asarray(f.labels, dtype=np.uint8) for f in sc.frames]
        timings["segmenter"] = (time.perf_counter() - t1) * 1e3
        reliefs = relief_cues(sc, cfg)
        touch, reasons, mt = run_methods(cfg.methods, sc, rgbs, labels, segs, self.pipeline, reliefs=reliefs)
        timings.update(mt)
        safe = np.asarray(sc.safe_mask, dtype=bool)
        boundary = np.asarray(sc.obstacle_boundary)
        family = str(sc.family)
        ground = ground_truth(sc)
        outcomes = [score_run(m, index, run, family, touch[m], safe, boundary, ground) for m in cfg.methods]
        return RunRecord(index, run, family, outcomes, timings, reasons)


def relief_cues(sc: Any, cfg: SilConfig) -> list[np.ndarray] | None:
    """The ground-truth relief cue per frame for perception="gt" (None otherwise, or with cfg.relief off):
    (ceil(H/4), ceil(W/4)) float32 P(not flat) in {0, 1}, the grid of the gt posteriors."""
    if cfg.perception != "gt" or not cfg.relief:
        return None
    from nsl_sim.relief import frame_not_flat, relief_grid

    out = []
    for f in sc.frames:
        h, w = np.asarray(f.labels).shape
        out.append(relief_grid(frame_not_flat(f), (-(-h // 4), -(-w // 4))))
    return out


def ground_truth(sc: Any) -> GroundTruth:
    """The final frame's ground truth on the ground (`metrics.GroundTruth`): where each pixel lies,
    which pixels see a person or a dog, which see ground that is not flat."""
    from nsl_schemas.taxonomy import CLASS_ID
    from nsl_sim.relief import frame_not_flat, ground_points

    f = sc.frames[-1]
    labels = np.asarray(f.labels)
    living = (labels == CLASS_ID["person"]) | (labels == CLASS_ID["dog"])
    return GroundTruth(ground_points(f), living, frame_not_flat(f))


def run_methods(methods: Sequence[str], sc: Any, rgbs: list[np.ndarray], labels: list[np.ndarray],
                segs: list[Any] | None, make_pipeline: Callable[[str, _Replay | None], Any], *,
                reliefs: list[np.ndarray] | None = None,
                ) -> tuple[dict[str, tuple[float, float] | None], dict[str, list[str]], dict[str, float]]:
    """Every method on one rendered approach.

    rgbs: the (perturbed) frames, oldest first; labels: the class map of each frame (the model's
    or the ground truth); segs: the model's `Segmentation`s (None for gt perception), replayed to
    the pipeline methods; make_pipeline(method, replay): a fresh pipeline; reliefs: the gt relief
    cue of each frame (`relief_cues`) for the pipeline methods, or None.
    Returns touchdown (x, y) px or None per method, the pipeline methods' top reasons on the final
    frame, and wall time per method (ms).
    """
    from .baselines import flow_touchdown, safe_mask_touchdown

    touch: dict[str, tuple[float, float] | None] = {}
    reasons: dict[str, list[str]] = {}
    times: dict[str, float] = {}
    for m in methods:
        t = time.perf_counter()
        if m == "safe-mask":
            touch[m] = safe_mask_touchdown(labels[-1])
        elif m == "flow":
            touch[m] = flow_touchdown(rgbs, labels[-1])
        else:
            replay = None
            if segs is not None:
                replay = _Replay()
                replay.load(segs)
            pipe = make_pipeline(m, replay)
            prop = list(_feed_frames(pipe, sc, rgbs, labels, reliefs))[-1].proposal
            touch[m] = _touchdown(prop)
            reasons[m] = list(prop.reasons[:3])
        times[m] = (time.perf_counter() - t) * 1e3
    return touch, reasons, times


def _feed_frames(pipe: Any, sc: Any, rgbs: list[np.ndarray], labels: list[np.ndarray],
                reliefs: list[np.ndarray] | None) -> Iterator[Any]:
    """Each frame of `sc` (oldest first) through `pipe`; yields its `nsl_pipeline.FrameResult`.

    What a drone knows and the camera stage sends: the image, the intrinsics, its height
    (rangefinder), its attitude (IMU) and the capture stamp; not the simulator's per-pixel GSD,
    which the pipeline derives from the altitude. reliefs: the gt relief cue per frame, or None.
    """
    for k, f in enumerate(sc.frames):
        yield pipe.process(rgbs[k], intrinsics=f.intrinsics, labels=labels[k], altitude_m=_opt(f, "altitude_m"),
                           attitude=_attitude(f), frame_id=k, stamp_ns=int(getattr(f, "stamp_ns", k * 500_000_000)),
                           relief=None if reliefs is None else reliefs[k])


def _touchdown(prop: Any) -> tuple[float, float] | None:
    """A proposal's touchdown (x, y) px, or None when it proposes no site."""
    ok = prop.status == "ok" and prop.touchdown_px is not None
    return (float(prop.touchdown_px[0]), float(prop.touchdown_px[1])) if ok else None


def _attitude(frame: Any) -> Any:
    """The frame's body attitude as a schema `Attitude`, or None when the frame has none."""
    if not all(hasattr(frame, a) for a in ("roll", "pitch", "yaw")):
        return None
    from nsl_schemas.messages import Attitude

    return Attitude(roll=float(frame.roll), pitch=float(frame.pitch), yaw=float(frame.yaw))


def _opt(obj: Any, name: str) -> Any:
    v = getattr(obj, name, None)
    return None if v is None else float(v)


# ----------------------------------------------------------------------------------- driver
_WORKER: Any = None  # this process's worker (an Evaluator, or a _RuleSetWorker): see _pool


def _init_worker(make: Callable[..., Any], args: tuple) -> None:
    # One core per worker: ONNX Runtime already runs with threads=1; keep OpenCV and BLAS there too.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    import cv2

    cv2.setNumThreads(1)
    global _WORKER
    _WORKER = make(*args)


def _work(task: tuple[int, int]) -> Any:
    assert _WORKER is not None
    return _WORKER.run(*task)


def _pool(make: Callable[..., Any], args: tuple, tasks: Sequence[tuple[int, int]], workers: int) -> Iterator[Any]:
    """`make(*args).run(index, run)` for every task, in completion order, over `workers` processes."""
    workers = min(workers, len(tasks))
    if workers <= 1:
        w = make(*args)
        for t in tasks:
            yield w.run(*t)
        return
    import multiprocessing as mp

    # spawn: every worker loads its own ONNX session and rule set; nothing forked mid-initialisation.
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(make, args)) as pool:
        yield from pool.imap_unordered(_work, tasks, chunksize=1)


def iter_records(cfg: SilConfig, tasks: list[tuple[int, int]]) -> Iterator[RunRecord]:
    """RunRecords for the (scenario, run) tasks, in completion order, over `cfg.workers` processes."""
    yield from _pool(Evaluator, (cfg,), tasks, cfg.workers)


# ----------------------------------------------------------------------------------- rule sets
@dataclass
class RuleSetRun:
    """One rule set's pass over one rendered approach, as `run_rule_sets` hands it to `inspect`.

    scenario: the rendered scenario (`frames`, final-frame `safe_mask` / `obstacle_boundary`, `family`);
    labels: the (H, W) uint8 class map each frame was given, oldest first; frames: the pipeline's
    `nsl_pipeline.FrameResult` per frame (graph, assessment, proposal); reasoner: the bridge `Reasoner` that ran
    the rules; outcome: the final frame's touchdown scored (`metrics.RunOutcome`).
    """

    name: str
    index: int
    run: int
    scenario: Any
    labels: list[np.ndarray]
    frames: list[Any]
    reasoner: Any
    outcome: RunOutcome


@dataclass
class RuleSetRecord:
    """Every rule set on one (scenario, run): outcome and `inspect`'s result per rule-set name.

    error: the run could not be rendered or assessed ("Type: message (file:line)"); then outcomes
    and details are empty.
    """

    index: int
    run: int
    family: str
    outcomes: dict[str, RunOutcome] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


class _RecordingPssg:
    """The real PSSG builder for the first rule set; keeps each graph for the others."""

    def __init__(self, builder: Any) -> None:
        self.builder = builder
        self.graphs: list[Any] = []

    def build(self, *args: Any, **kwargs: Any) -> Any:
        g = self.builder.build(*args, **kwargs)
        self.graphs.append(g)
        return g

    def reset(self) -> None:
        self.builder.reset()


class _ReplayPssg:
    def __init__(self, graphs: list[Any]) -> None:
        self._queue = list(graphs)

    def build(self, *args: Any, **kwargs: Any) -> Any:
        return self._queue.pop(0)

    def reset(self) -> None:
        pass


class _RuleSetWorker:
    """Per-process state of `run_rule_sets`: each rule set compiled once, the segmenter loaded once."""

    def __init__(self, cfg: SilConfig, rules: tuple[tuple[str, str | None], ...],
                 inspect: Callable[[RuleSetRun], Any] | None) -> None:
        from nsl_reasoner.bridge import Reasoner

        self.cfg = cfg
        self.reasoners = {name: Reasoner(path) for name, path in rules}
        self.inspect = inspect
        self.segmenter = None
        if cfg.perception == "model":
            from nsl_segmenter import Segmenter

            self.segmenter = Segmenter(cfg.model_path, threads=1)
        self.ranker_cfg = cfg.ranker_config()
        self.pssg_cfg = cfg.pssg_config()

    def run(self, index: int, run: int) -> RuleSetRecord:
        try:
            return self._run(index, run)
        except Exception as e:  # reported per run; the other runs go on
            import traceback

            where = traceback.extract_tb(e.__traceback__)[-1]
            msg = str(e).strip().splitlines()[-1][:300] if str(e).strip() else ""
            return RuleSetRecord(index, run, "?", error=f"{type(e).__name__}: {msg} ({Path(where.filename).name}:"
                                 f"{where.lineno})")

    def _run(self, index: int, run: int) -> RuleSetRecord:
        from nsl_pipeline import Pipeline
        from nsl_pssg import PssgBuilder

        cfg = self.cfg
        sc, rgbs = render(cfg, index, run)
        if self.segmenter is not None:
            segs = [self.segmenter.segment(rgb) for rgb in rgbs]
            labels = [s.labels for s in segs]
        else:
            segs = None
            labels = [np.asarray(f.labels, dtype=np.uint8) for f in sc.frames]
        family = str(sc.family)
        safe = np.asarray(sc.safe_mask, dtype=bool)
        boundary = np.asarray(sc.obstacle_boundary)
        rec = RuleSetRecord(index, run, family)
        reliefs = relief_cues(sc, cfg)
        ground = ground_truth(sc)
        graphs: list[Any] | None = None  # built by the first rule set, replayed to the others
        for name, reasoner in self.reasoners.items():
            replay = None
            if segs is not None:
                replay = _Replay()
                replay.load(segs)
            pssg: Any = (_RecordingPssg(PssgBuilder(self.pssg_cfg) if self.pssg_cfg is not None else PssgBuilder())
                         if graphs is None else _ReplayPssg(graphs))
            pipe = Pipeline(perception=cfg.perception, mission=cfg.mission, segmenter=replay, reasoner=reasoner,
                            ranker_config=self.ranker_cfg, pssg=pssg)
            frames = list(_feed_frames(pipe, sc, rgbs, labels, reliefs))
            if graphs is None:
                graphs = pssg.graphs
            outcome = score_run(name, index, run, family, _touchdown(frames[-1].proposal), safe, boundary, ground)
            rec.outcomes[name] = outcome
            if self.inspect is not None:
                rec.details[name] = self.inspect(RuleSetRun(name, index, run, sc, labels, frames, reasoner, outcome))
        return rec


def run_rule_sets(cfg: SilConfig, rules: Sequence[tuple[str, str | None]], tasks: Sequence[tuple[int, int]], *,
                  inspect: Callable[[RuleSetRun], Any] | None = None) -> Iterator[RuleSetRecord]:
    """Each rule set through the `neurosymland` pipeline on each (scenario, run), in completion order.

    rules: (name, rule file) pairs, None = the shipped landing.scl. Per task the approach is rendered
    (`render`), segmented and turned into PSSG graphs once; every rule set then runs on the *same*
    graphs, so a difference in outcome comes from the rules alone. The frames are fed and the final
    touchdown scored as `evaluate` does it (attitude, altitude, stamps, relief cue; near_living and
    terrain counts). `inspect(run)` runs inside the worker for each rule set
    and its (picklable) result lands in `RuleSetRecord.details`; with `cfg.workers` > 1 it must be
    picklable itself (a module-level function or an instance of a module-level class). A run that
    raises becomes a record with `error` set. Only `cfg`'s suite, perception, frames, size, mission,
    model_path, workers, cache_dir, missions_path and pssg are used.
    """
    cfg.validate()
    names = [n for n, _ in rules]
    if not names or len(set(names)) != len(names):
        raise SilError(f"rule sets need distinct names, got {names}")
    yield from _pool(_RuleSetWorker, (cfg, tuple(rules), inspect), tasks, cfg.workers)


def model_identity(cfg: SilConfig) -> dict[str, Any]:
    """Which segmenter model the numbers come from (path and SHA-256), or the ground truth."""
    if cfg.perception == "gt":
        return {"perception": "gt"}
    from nsl_segmenter.core import resolve_model_path

    path = resolve_model_path(cfg.model_path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"path": str(path), "sha256": digest}




def evaluate(cfg: SilConfig, *, progress: Callable[[int, int], None] | bool = False) -> dict[str, Any]:
    """Runs the evaluation and returns the result document (see the module docstring and docs/DESIGN.md#evaluation).

    progress: True for a tqdm bar on stderr, or a callback(done, total), or False.
    """
    cfg.validate()
    indices = cfg.scenarios if cfg.scenarios is not None else scenario_indices(cfg.suite)
    cfg = SilConfig(**{**asdict(cfg), "scenarios": tuple(indices)})
    tasks = [(i, r) for i in indices for r in range(cfg.runs)]
    model = model_identity(cfg)
    t0 = time.time()
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="run", desc=f"sil {cfg.perception} {cfg.perturb}", dynamic_ncols=True)
    records: list[RunRecord] = []
    for rec in iter_records(cfg, tasks):
        records.append(rec)
        if bar is not None:
            ok = sum(o.safe for o in rec.outcomes)
            bar.set_postfix_str(f"#{rec.index} r{rec.run} safe {ok}/{len(rec.outcomes)}", refresh=False)
            bar.update(1)
        elif callable(progress):
            progress(len(records), len(tasks))
    if bar is not None:
        bar.close()
    wall = time.time() - t0
    records.sort(key=lambda r: (r.index, r.run))
    return build_document(cfg, records, model, wall)


def build_document(cfg: SilConfig, records: list[RunRecord], model: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """The JSON result: the summary of docs/DESIGN.md#evaluation, per family, per scenario, failures, and a meta block."""
    outcomes = [o for r in records for o in r.outcomes]
    methods = summarize(outcomes)
    per_sc: list[dict[str, Any]] = []
    by_index: dict[int, list[RunRecord]] = {}
    for r in records:
        by_index.setdefault(r.index, []).append(r)
    failures: dict[str, list[int]] = {m: [] for m in cfg.methods}
    for i, recs in by_index.items():
        entry: dict[str, Any] = {"index": i, "family": recs[0].family, "safe": {}, "runs": {}}
        for m in cfg.methods:
            outs = [o for rr in recs for o in rr.outcomes if o.method == m]
            s = summarize(outs)[m]
            entry["safe"][m] = s["safe"] == 1
            entry["runs"][m] = [{k: v for k, v in o.to_json().items() if k not in ("method", "scenario", "family")}
                                for o in outs]
            if s["safe"] != 1:
                failures[m].append(i)
        reasons = {m: recs[0].reasons[m] for m in recs[0].reasons}
        if reasons:
            entry["reasons_run0"] = reasons
        per_sc.append(entry)
    times: dict[str, list[float]] = {}
    for r in records:
        for k, v in r.timings_ms.items():
            times.setdefault(k, []).append(v)
    return {
        "suite": cfg.suite,
        "scenarios": len(by_index),
        "runs": cfg.runs,
        "perception": cfg.perception,
        "perturb": cfg.perturb,
        "strength": cfg.strength if cfg.perturb != "none" else 0.0,
        "seed": cfg.seed,
        "mission": cfg.mission,
        "missions_file": cfg.missions_path,
        "pssg_settings": dict(cfg.pssg),
        "relief_cue": _relief_cue(cfg),
        "frames": cfg.frames,
        "size": list(cfg.size),
        "scenario_indices": list(by_index),
        "model": model,
        "methods": methods,
        "families": summarize_by(outcomes, "family"),
        "failures": failures,
        "per_scenario": per_sc,
        "meta": {
            "wall_s": round(wall_s, 1),
            "workers": cfg.workers,
            "machine": describe(),
            "python": platform.python_version(),
            "median_ms_per_run": {k: round(float(np.median(v)), 1) for k, v in times.items()},
            "started_unix": int(time.time() - wall_s),
        },
    }


def _relief_cue(cfg: SilConfig) -> str:
    if cfg.perception == "gt":
        return "simulator height map (nsl_sim.relief)" if cfg.relief else "none"
    return "the segmenter's relief output where its model has one"


def deterministic_part(doc: dict[str, Any]) -> dict[str, Any]:
    """The result without its "meta" block (wall time, machine): what must repeat exactly."""
    return {k: v for k, v in doc.items() if k != "meta"}
