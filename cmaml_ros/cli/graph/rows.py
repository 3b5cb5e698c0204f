"""How the graph tools print nodes and topics (ROS-free: the daemon's client side uses it)."""

from __future__ import annotations


# --- the client side -------------------------------------------------------------------------
def node_names(pairs, show_hidden: bool = False) -> list[str]:
    """'/ns/name' of (name, namespace) pairs, sorted; helper nodes (a leading underscore,
    ROS 2's convention) only with show_hidden."""
    return sorted(
        f"{ns.rstrip('/')}/{n}" for n, ns in pairs if show_hidden or not n.startswith("_")
    )


def topic_rows(topics, show_types: bool = True) -> list[str]:
    rows = sorted((n, list(t)) for n, t in topics)
    return [f"{n} [{', '.join(t)}]" if show_types else n for n, t in rows]
