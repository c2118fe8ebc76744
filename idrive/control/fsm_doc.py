"""The state tables, printed: markdown for reading, mermaid for drawing (``idrive fsm``)."""

from __future__ import annotations

from idrive.control._state import TABLES, Go, Ignore, Refuse


def _cell(outcome: object) -> str:
    if isinstance(outcome, Go):
        return f"→ {outcome.to}" + (f" ({outcome.action})" if outcome.action else "")
    if isinstance(outcome, Ignore):
        return f"· ignore: {outcome.reason}"
    if isinstance(outcome, Refuse):
        return f"✗ refuse: {outcome.reason}"
    return "?"


def failsafe_markdown() -> str:
    """The failsafe table (``idrive.control.failsafe``): each condition, its bound, its action, how it clears."""
    from idrive.control.failsafe import table

    out = ["## failsafe\n", "| cause | action | detection | debounce s | clears | clear after s |",
           "| --- | --- | --- | --- | --- | --- |"]
    for r in table():
        out.append(f"| {r['cause']} | {r['action']} | {r['detect']} | {r['debounce_s']:g} | {r['clear']} | "
                   f"{r['clear_s']:g} |")
    return "\n".join(out) + "\n"


def markdown() -> str:
    out = []
    for name, (table, states, events) in TABLES.items():
        out.append(f"## {name}\n")
        out.append("| state | event | outcome |")
        out.append("| --- | --- | --- |")
        for st in states:
            for ev in events:
                out.append(f"| {st.value} | {ev.value} | {_cell(table[(st, ev)])} |")
        out.append("")
    out.append(failsafe_markdown())
    return "\n".join(out)


def mermaid() -> str:
    return "\n".join(mermaid_diagrams())


def mermaid_diagrams() -> list[str]:
    """One diagram per table (a mermaid block holds one diagram)."""
    diagrams = []
    for name, (table, states, events) in TABLES.items():
        out = [f"%% {name}", "stateDiagram-v2"]
        for st in states:
            for ev in events:
                o = table[(st, ev)]
                if not isinstance(o, Go) or o.to == st.value:
                    continue
                modes = [s.value for s in states if s.value not in ("moving", "unknown")]
                targets = [o.to] if o.to != "target" else modes
                for to in targets:
                    out.append(f"    {st.value} --> {to}: {ev.value}")
        diagrams.append("\n".join(out))
    return diagrams
