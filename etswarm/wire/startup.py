"""The start-up every run process shares (the plant and each agent): its security, endpoints and access rules,
then its Zenoh session, with one line for each way that can fail."""

from __future__ import annotations

from dataclasses import dataclass

from etswarm.errors import EtswarmError, SessionFailed


@dataclass
class Endpoints:
    """A run process's links: ``scheme`` ``"tls"`` (with its ``tls`` settings and access ``rules``) or ``"tcp"``
    (insecure), where it listens and whom it connects to, from the Zenoh session file ``zenoh_config``."""

    scheme: str
    tls: dict | None
    listen: list
    connect: list
    rules: dict | None
    zenoh_config: str
    gossip_links: bool = True  # False: links only to the endpoints given (``[deployment] peer_links = "graph"``)


def endpoints(scn, run: str, role: str, *, credentials: str | None, insecure: bool, listen, connect,
              zenoh_config: str) -> Endpoints:
    """The endpoints of ``role``'s process: TLS with the identities in ``credentials`` and the access rules of
    its role, or plain TCP with ``insecure`` (one of the two). ``listen`` and ``connect`` are endpoints with the
    scheme written as ``{scheme}`` (``"{scheme}/127.0.0.1:7448"``). With ``[deployment] peer_links = "graph"``
    the process links to ``connect`` only, never to a peer it hears of (a big team). Every setting is
    checked here (EtswarmError
    or ValueError, one line)."""
    from etswarm.wire import acl, credentials as creds, transport

    if insecure and credentials:
        raise EtswarmError("give --credentials DIR or --insecure, not both")
    if not insecure and not credentials:
        raise EtswarmError("give --credentials DIR (etswarm credentials CONFIG --out DIR issues them) or --insecure")
    try:
        scheme, tls = ("tcp", None) if insecure else ("tls", creds.tls(credentials, role))
    except ValueError as exc:
        raise EtswarmError(str(exc)) from None
    listen = [e.format(scheme=scheme) for e in listen]
    connect = [e.format(scheme=scheme) for e in connect]
    rules = acl.for_process(scn, run, role) if tls else None
    gossip_links = scn.model.deployment.peer_links != "graph"
    transport.session_config(zenoh_config, listen=listen, connect=connect, tls=tls, access_control=rules,
                             gossip_links=gossip_links)  # (a bad endpoint or setting is said now)
    return Endpoints(scheme, tls, listen, connect, rules, zenoh_config, gossip_links)


def open_session(ep: Endpoints, scn, *, max_message_bytes: int | None = None):
    """Open the process's Zenoh session, taking messages up to ``max_message_bytes`` (the largest its run
    sends it, :mod:`etswarm.wire.sizes`); SessionFailed if it cannot."""
    from etswarm.wire import transport

    dep = scn.model.deployment
    try:
        return transport.open_session(ep.zenoh_config, listen=ep.listen, connect=ep.connect, tls=ep.tls,
                                      access_control=ep.rules, lease_s=dep.lease_s, keep_alive=dep.keep_alive,
                                      max_message_bytes=max_message_bytes, gossip_links=ep.gossip_links)
    except Exception as exc:  # zenoh raises ZError for a taken port or a bad endpoint
        taken = transport.port_taken(exc)
        where = ep.listen[0] if ep.listen else "?"
        raise SessionFailed(f"cannot open the Zenoh session on {where}" + (" (the port is taken)" if taken
                                                                            else f" ({exc})"), taken) from None
