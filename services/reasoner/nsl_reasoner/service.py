"""Reasoner stage shell: `nsl/{v}/pssg/graph` -> `nsl/{v}/reasoner/assessment`, and rule hot swap.

Hot swap (docs/DESIGN.md#reasoning): a query on `nsl/{v}/rules` carrying a `RuleSet` offers a new
rule set. Zenoh's thread only queues the query (at most `DEPLOY_QUEUE`; more are answered "busy");
a worker thread vets it (`hotswap.vet_isolated`: name, size, control characters, compile, lint, the
shipped fixtures, in a child process with a memory and a time limit) and replies with a
`RuleSetReply`: accepted with the new identity, or refused with the kind and reason while the old
set keeps running. A refusal is counted in the stage's
health by kind (`rules:size`, `rules:lint`, `rules:fixtures`, `rules:decode`, ...). The swap is one
reference assignment; each frame reads the reference once, so every frame is assessed by exactly
one rule set and the first frame after the reply carries the new identity. A swap lasts until the
process ends: a restarted reasoner runs the rules it was started with.

The rule set in force is a `RuleSet` on `nsl/{v}/reasoner/rules` (`Keys.rules_in_force`): put after
every swap and answered to a query, so a recorder (`nsl replay record`) or the ground station
knows the text behind each assessment's `rules` identity.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading

import zenoh
from nsl_runtime import Stage, StageContext
from nsl_schemas import Assessment, Keys, PssgGraph, RuleSet, RuleSetReply, SchemaError, decode, encode

from .bridge import Reasoner
from .hotswap import MAX_RULES_BYTES, RulesRefused, vet_isolated

__all__ = ["reasoner_stage", "DEPLOY_QUEUE", "MAX_QUERY_BYTES"]

log = logging.getLogger("nsl.reasoner")
DEPLOY_QUEUE = 4  # rule-set queries waiting to be vetted; one vetting takes a fraction of a second
# The envelope and the name around the largest rule text (msgpack adds a few bytes per field; the
# text's UTF-8 is at most MAX_RULES_BYTES).
MAX_QUERY_BYTES = MAX_RULES_BYTES + 4096


class _RuleSlot:
    """The reasoner in force. `current` is read once per frame; `swap` replaces it between frames."""

    def __init__(self, reasoner: Reasoner) -> None:
        self.current = reasoner

    def swap(self, reasoner: Reasoner) -> str:
        old, self.current = self.current.rules_id, reasoner
        return old


def reasoner_stage(vehicle: str, reasoner: Reasoner | None = None, *, vet_timeout_s: float = 60.0) -> Stage:
    """The stage; `vet_timeout_s`: how long a rule set's checks may run (in a child process) before it is refused."""
    keys = Keys(vehicle)
    slot = _RuleSlot(reasoner if reasoner is not None else Reasoner())

    def process(graph: PssgGraph, _ctx: StageContext) -> Assessment:
        return slot.current.assess(graph)

    def answer(query: zenoh.Query, ctx: StageContext) -> None:
        """Vet the offered rule set and reply; never raises (a bad query is refused and counted)."""
        in_force = slot.current.rules_id

        def refuse(kind: str, reason: str, offered: str = "") -> None:
            ctx.drop(f"rules:{kind}", f"{keys.rules}: refused a rule set: {reason}")
            query.reply(keys.rules, encode(RuleSetReply(vehicle=vehicle, accepted=False, rules=in_force,
                                                        offered=offered, kind=kind, reason=reason)))

        payload = query.payload
        raw = b"" if payload is None else payload.to_bytes()
        if len(raw) > MAX_QUERY_BYTES:
            refuse("size", f"a {len(raw)}-byte query, more than the {MAX_QUERY_BYTES} a rule set may take")
            return
        try:
            msg = decode(raw)
        except SchemaError as exc:
            refuse("decode", str(exc) if raw else "the query carries no rule set (payload empty)")
            return
        if not isinstance(msg, RuleSet):
            refuse("schema", f"schema {msg.SCHEMA} is not {RuleSet.SCHEMA}")
            return
        if msg.vehicle != vehicle:
            refuse("vehicle", f"a rule set for vehicle {msg.vehicle!r} on {vehicle!r}'s key")
            return
        try:
            vetted = vet_isolated(msg.name, msg.text, like=slot.current, timeout_s=vet_timeout_s)
        except RulesRefused as exc:
            refuse(exc.kind, str(exc), exc.identity)
            return
        old = slot.swap(vetted.reasoner)
        note = "already in force" if old == vetted.identity else f"replaces {old}"
        log.info("reasoner: rule set %s taken (%s; %d fixture cases passed)", vetted.identity, note, vetted.cases)
        ctx.publish(keys.rules_in_force, RuleSet(vehicle=vehicle, name=msg.name, text=msg.text))
        query.reply(keys.rules, encode(RuleSetReply(vehicle=vehicle, accepted=True, rules=vetted.identity,
                                                    offered=vetted.identity, reason=note)))

    def setup(ctx: StageContext, stack: contextlib.ExitStack) -> None:
        pending: queue.Queue[zenoh.Query] = queue.Queue(maxsize=DEPLOY_QUEUE)
        done = threading.Event()

        def on_query(query: zenoh.Query) -> None:
            try:
                pending.put_nowait(query)
            except queue.Full:
                ctx.drop("rules:busy", f"{keys.rules}: {DEPLOY_QUEUE} rule sets already waiting; refused one")
                query.reply(keys.rules, encode(RuleSetReply(vehicle=vehicle, accepted=False,
                                                            rules=slot.current.rules_id, kind="busy",
                                                            reason=f"{DEPLOY_QUEUE} rule sets already waiting")))

        def worker() -> None:
            while not (done.is_set() or ctx.stop.is_set()):
                try:
                    query = pending.get(timeout=0.1)
                except queue.Empty:
                    continue
                try:
                    answer(query, ctx)
                except Exception as exc:  # a reply that could not be sent, a bug: the stage keeps serving
                    ctx.drop(f"rules:{type(exc).__name__}", f"{keys.rules}: {type(exc).__name__}: {exc}", exc)
                finally:
                    del query  # dropping the query sends Zenoh's final reply

        def on_in_force(query: zenoh.Query) -> None:
            current = slot.current
            name = current.rules_id.rsplit("@", 1)[0] or "rules.scl"
            query.reply(keys.rules_in_force, encode(RuleSet(vehicle=vehicle, name=name, text=current.source)))

        thread = threading.Thread(target=worker, name="reasoner-rules", daemon=True)
        stack.enter_context(ctx.session.declare_queryable(keys.rules_in_force, on_in_force))
        stack.enter_context(ctx.session.declare_queryable(keys.rules, on_query))
        thread.start()

        def stop_worker() -> None:
            done.set()
            thread.join(timeout=5.0)

        stack.callback(stop_worker)  # runs before the queryable is undeclared (LIFO)

    return Stage(name="reasoner", input_key=keys.graph, output_key=keys.assessment, accepts=(PssgGraph,),
                 process=process, setup=setup)
