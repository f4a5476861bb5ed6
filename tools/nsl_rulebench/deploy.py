"""`nsl rules deploy`: send a rule set to the running reasoners and collect each one's answer.

The ground side of the hot swap (docs/DESIGN.md#reasoning, the reasoner side is
`nsl_reasoner.service`): one Zenoh query on `nsl/{v}/rules` (`nsl_schemas.Keys.rules`, which the
router lets only the ground identity query, docs/SECURITY.md) carrying a `RuleSet`, delivered to
every reasoner of the vehicle; each replies with a `RuleSetReply` (taken with the new identity, or
refused with the kind and reason). Before anything is sent the file goes through the same checks
the reasoner runs (`nsl_reasoner.hotswap.vet_rules`), so a set that would be refused is refused
here, with every diagnostic, and never reaches the bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["DeployResult", "send_rules"]


@dataclass
class DeployResult:
    """What came back: one `RuleSetReply` per reasoner, and replies that could not be read."""

    replies: list = field(default_factory=list)  # nsl_schemas.RuleSetReply
    errors: list[str] = field(default_factory=list)

    @property
    def accepted(self) -> bool:
        return bool(self.replies) and all(r.accepted for r in self.replies) and not self.errors


def send_rules(zopts, vehicle: str, name: str, text: str, *, timeout_s: float = 10.0) -> DeployResult:
    """Query `nsl/{vehicle}/rules` with the rule set; wait up to `timeout_s` for every reasoner's reply.

    zopts: `nsl_runtime.ZenohOptions`. Raises ConnectionError when the session cannot be opened.
    """
    import zenoh
    from nsl_runtime import zenoh_config
    from nsl_schemas import Keys, RuleSet, RuleSetReply, SchemaError, decode, encode

    key = Keys(vehicle).rules
    payload = encode(RuleSet(vehicle=vehicle, name=name, text=text))
    try:
        session = zenoh.open(zenoh_config(zopts))
    except Exception as exc:  # zenoh's own ZError for bad endpoints, ports in use
        raise ConnectionError(f"could not open the Zenoh session: {exc}") from None
    out = DeployResult()
    try:
        # every reasoner must answer: no consolidation (their replies share one key), all queryables
        for reply in session.get(key, payload=payload, timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is None:
                err = reply.err
                out.errors.append(f"{key}: error reply: {err.payload.to_string() if err is not None else '?'}")
                continue
            try:
                msg = decode(reply.ok.payload.to_bytes())
            except SchemaError as exc:
                out.errors.append(f"{reply.ok.key_expr}: unreadable reply: {exc}")
                continue
            if not isinstance(msg, RuleSetReply):
                out.errors.append(f"{reply.ok.key_expr}: a {msg.SCHEMA} reply, not {RuleSetReply.SCHEMA}")
                continue
            out.replies.append(msg)
    finally:
        session.close()
    return out
