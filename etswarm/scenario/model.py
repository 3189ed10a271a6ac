"""The scenario file's keys: pydantic models with every key's type, default, unit and meaning (its description).

The reference page of the docs is generated from these descriptions; units are in brackets. Strict types: a
string where a number belongs (``duration = "3"``) is refused, not converted.
"""

from __future__ import annotations

import difflib
import math
import re
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

NAME = re.compile(r"[A-Za-z0-9._-]{1,64}")  # a scenario's name: it names run folders, so no path in it
TRIGGER_KINDS = ("always", "periodic", "estimation_error", "lyapunov")


def F(default=..., description: str = "", **kw):
    """A field with its description (what the reference page says of the key)."""
    return Field(default, description=description, **kw)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False,
                              ser_json_inf_nan="constants", populate_by_name=True)


class RandomModel(_Strict):
    """Random initial conditions, drawn from the run's seed (:mod:`etswarm.maths.noise`) [m]."""

    random: Literal["uniform", "normal"] = F(description="the distribution")
    count: int | None = F(None, ge=2, le=100_000,
                          description="the number of robots N (initial positions only: it sets the team's size)")
    low: float | list[float] = F(0.0, description="uniform: lower bound, one or one per dimension [m]")
    high: float | list[float] = F(1.0, description="uniform: upper bound, one or one per dimension [m]")
    mean: float | list[float] | Literal["true"] = F(
        0.0, description='normal: mean, one or one per dimension [m]; "true" (estimates): around the true positions')
    std: float = F(1.0, ge=0, description="normal: standard deviation [m]")


#: A plug-in's name (a trigger, a robot model): ``module:function`` (a module on the path, or a file ``module.py`` beside the scenario).
PLUGIN_KIND = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*")

def built_in_or_plugin(v: str, kinds, key: str, form: str) -> str:
    """``v`` if it is one of the built-in ``kinds`` or a plug-in's name (:data:`PLUGIN_KIND`)."""
    if v not in kinds and not PLUGIN_KIND.fullmatch(v):
        raise ValueError(f"{key} must be one of {', '.join(kinds)} or a plug-in '{form}', got {v!r}")
    return v


#: The built-in robot models (:mod:`etswarm.maths.robots`).
ROBOT_MODELS = ("single_integrator", "unicycle", "double_integrator")


class RobotsModel(_Strict):
    """``[robots]``: the team's initial state."""

    initial_positions: Annotated[list[list[float]], Field(min_length=2)] | RandomModel = F(
        description="each robot's position [[x, y], ...] (robots 1..N in order) [m], or a random draw "
                    "{random, count, ...}: its length is the team's size N")
    initial_estimates: Literal["zeros", "true"] | list[list[float]] | list[list[list[float]]] | RandomModel = F(
        "zeros", description='every agent\'s initial estimate of the team: "zeros" (the thesis\'s), "true", one '
                             "list of N positions for all, one per agent, or a random draw [m]")
    model: str = F("single_integrator", description="what the plant integrates (docs/guide/robots.md): "
                                                    "single_integrator (the thesis's), unicycle (2-D), "
                                                    'double_integrator, or a plug-in "module:name"')
    offset_m: float = F(0.1, gt=0, le=1e6, description="unicycle: how far ahead of the axle the controlled point "
                                                       "is, ℓ [m]")
    v_max: float = F(2.0, gt=0, le=1e6, description="unicycle: the largest forward speed |v| [m/s]")
    omega_max: float = F(20.0, gt=0, le=1e6, description="unicycle: the largest turn rate |ω| [rad/s]")
    k_v: float = F(10.0, gt=0, le=1e9, description="double_integrator: the velocity loop's gain [1/s]")
    a_max: float = F(5.0, gt=0, le=1e9, description="double_integrator: the largest acceleration ‖a‖ [m/s²]")
    headings: list[float] | None = F(None, description="unicycle: each robot's initial heading [rad] (default 0)")
    params: dict[str, float] = F(default_factory=dict, description="a plug-in model's parameters (by name)")

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str) -> str:
        return built_in_or_plugin(v, ROBOT_MODELS, "robots.model", "module:name")

    @field_validator("headings")
    @classmethod
    def _finite_headings(cls, v):
        if v is not None and not all(math.isfinite(h) and abs(h) <= 1e6 for h in v):
            raise ValueError("robots.headings: finite angles [rad]")
        return v

    @model_validator(mode="after")
    def _params_for_plugins(self):
        if self.params and self.model in ROBOT_MODELS:
            raise ValueError(f"robots.params is for a plug-in model; {self.model!r} takes offset_m, v_max, "
                             "omega_max (unicycle) or k_v, a_max (double_integrator)")
        for name, value in self.params.items():
            if not math.isfinite(value):
                raise ValueError(f"robots.params.{name} = {value!r}: a finite number")
        return self

    def model_params(self) -> dict:
        """The values a model's parameters are taken from: the built-in keys and ``params``."""
        return {"offset_m": self.offset_m, "v_max": self.v_max, "omega_max": self.omega_max, "k_v": self.k_v,
                "a_max": self.a_max, **self.params}


class NoiseModel(_Strict):
    """``[noise]``: noise on what each robot measures of its own position and on the inputs it applies."""

    position_std: float = F(0.0, ge=0, le=1e6, description="standard deviation of each measured own position [m]")
    input_std: float = F(0.0, ge=0, le=1e6, description="standard deviation added to each applied input [m/s]")


class GraphModel(_Strict):
    """``[graph]``: who hears whom (a_ij = 1: robot j sends to robot i, (2.11)); it must be strongly connected."""

    kind: Literal["ring", "adjacency", "edges", "complete", "random_geometric", "knn", "lattice", "erdos_renyi"] = F(
        "ring", description="ring (robot i hears robot i-1), adjacency (the matrix), edges (the list), complete; "
                            "for teams of any size: random_geometric (robots within radius of each other's initial "
                            "position, both ways), knn (each robot hears its k nearest initial positions), lattice "
                            "(a 2-D or 3-D grid of robots by number, 4 or 6 neighbours, both ways), erdos_renyi "
                            "(each link with probability p)")
    adjacency: list[list[int]] | None = F(None, description="N x N of 0/1, a_ij = 1: j sends to i (kind adjacency)")
    edges: list[list[int]] | None = F(None, description="[[sender, receiver], ...], robots 1..N (kind edges)")
    radius: float | None = F(None, gt=0, le=1e9, description="random_geometric: the links' reach [m]")
    k: int | None = F(None, ge=1, description="knn: how many nearest robots each robot hears")
    mutual: bool = F(True, description="knn: the nearest hear the robot too (both ways), else directed links only")
    p: float | None = F(None, gt=0, le=1, description="erdos_renyi: each link's probability")
    directed: bool = F(True, description="erdos_renyi: each direction drawn on its own, else each pair both ways")
    seed: int | None = F(None, ge=0, lt=2**63, description="erdos_renyi: its draw's seed (default: the run's seed)")
    strongly_connected: bool = F(
        False, description="repair a generated graph that is not strongly connected: while robot 1's strongly "
                           "connected component is not the team, link it both ways to the nearest robot outside "
                           "(initial positions; lattice and erdos_renyi: grid cells or robot numbers); the pairs "
                           "added are logged and in summary.json. Off: such a graph is refused")

    @model_validator(mode="after")
    def _parameters_of_its_kind(self):
        need = {"random_geometric": "radius", "knn": "k", "erdos_renyi": "p"}
        if self.kind in need and getattr(self, need[self.kind]) is None:
            raise ValueError(f"graph.kind = {self.kind!r} needs graph.{need[self.kind]}")
        for key, kind in (("radius", "random_geometric"), ("k", "knn"), ("p", "erdos_renyi"),
                          ("seed", "erdos_renyi")):
            if getattr(self, key) is not None and self.kind != kind:
                raise ValueError(f"graph.{key} is for graph.kind = {kind!r}, not {self.kind!r}")
        if self.strongly_connected and self.kind in ("ring", "complete", "adjacency", "edges"):
            raise ValueError(f"graph.strongly_connected repairs a generated graph; a {self.kind!r} graph is given "
                             "as it is")
        return self


class PathModel(_Strict):
    """``[tasks.centroid_path]``: the desired centroid, a cubic from start to goal with zero end velocities (2.27)."""

    kind: Literal["cubic"] = F("cubic", description="the path's shape")
    start: list[float] = F(description="where the centroid starts [m], one value per dimension")
    goal: list[float] = F(description="where it ends [m]")
    duration: float = F(gt=0, description="how long it travels (it holds the goal afterwards) [s]")


class FormationModel(_Strict):
    """``[tasks.formation_shape]``: the desired formation as each robot's offset from the centroid: the offsets,
    or a shape of any size."""

    offsets: list[list[float]] | None = F(None, description="one vertex offset per robot, [[x, y], ...] in robot "
                                                            "order [m]")
    shape: Literal["circle", "grid", "sphere", "random"] | None = F(
        None, description="instead of offsets: robots 1..N in order on a circle (x-y plane), a near-square or "
                          "near-cubic grid, a sphere (3-D, the Fibonacci lattice) or drawn in a cube, centred")
    scale: float = F(1.0, gt=0, le=1e9, description="the shape's size: a circle's or sphere's radius, a grid's "
                                                    "spacing, a random cube's half side [m]")

    @model_validator(mode="after")
    def _offsets_or_shape(self):
        if (self.offsets is None) == (self.shape is None):
            raise ValueError("give offsets or a shape (not both)")
        return self


class TasksModel(_Strict):
    """``[tasks]``: which of the two tasks are controlled (the switches s1, s2 of (2.36)) and their targets."""

    centroid: bool = F(True, description="control the centroid (task 1, (2.14))")
    formation: bool = F(True, description="control the formation (task 2, (2.16))")
    centroid_path: PathModel = F(description="the desired centroid path")
    formation_shape: FormationModel = F(description="the desired formation")


class GainsModel(_Strict):
    """``[gains]``: the observer's and the controller's gains."""

    observer: float = F(gt=0, description="k_o, the observer's gain (2.57) [1/s]")
    centroid: float = F(1.0, gt=0, description="k_1, the centroid task's gain (2.43) [1/s]")
    formation: float = F(1.0, gt=0, description="k_2, the formation task's gain (2.43) [1/s]")


class DynamicModel(_Strict):
    """``[trigger.dynamic]``: Girard's dynamic variant of the trigger (:mod:`etswarm.maths.trigger`)."""

    beta: float = F(1.0, ge=0, le=1e6, description="β of η̇ = −β η + g [1/s]")
    theta: float = F(10.0, gt=0, le=1e300, description="θ: it fires when η + θ g < 0 (θ → ∞: the static trigger)")
    eta0: float = F(0.0, ge=0, le=1e6, description="η(0), every agent's [m]")




#: The built-in kinds' numbers a plug-in may declare as parameters too.
SHARED_WITH_PLUGINS = ("sigma", "delta_bar", "epsilon", "period", "omega0", "omega_rate")


class TriggerModel(_Strict):
    """``[trigger]``: when an agent broadcasts its estimate (docs/how-it-is-computed.md); a plug-in's own
    parameters are keys of this table too (docs/guide/plugins.md)."""

    model_config = ConfigDict(extra="allow", strict=True, frozen=True, allow_inf_nan=False,
                              ser_json_inf_nan="constants", populate_by_name=True)

    kind: str = F("estimation_error", description="always (every step), periodic, estimation_error (2.69), lyapunov "
                                                  '(2.86), or a plug-in "module:function"')
    sigma: float = F(0.5, description="σ ∈ (0, 1) of both event triggers")
    delta_bar: float = F(1.0, gt=0, description="δ̄ of the estimation-error trigger (2.69) [m]")
    epsilon: float = F(0.3, gt=0, description="ε of the estimation-error trigger (2.69), with λ_M + ε < 0 [1/s]")
    period: int = F(10, ge=1, description="the periodic trigger's period [steps]")
    mu: Literal["theory"] | float = F("theory", description='μ of the Lyapunov trigger (2.86): "theory" computes '
                                                             "(2.85), or a number ≥ 0")
    d: float | None = F(None, gt=0, description="d of (2.77) for μ = theory (default λ_Qm / (2 λ_PM))")
    omega0: float = F(1e-4, gt=0, description="ω0 of the Lyapunov trigger's floor ω(t) = ω0 e^{-λω t} (2.87) [m²]")
    omega_rate: float = F(0.5, gt=0, description="λω of (2.87) [1/s]")
    check_every: int = F(1, ge=1, le=10**9, description="h: the condition is checked only every h steps (the "
                                                         "periodic event-triggered variant; 1: every step)")
    dynamic: DynamicModel | None = F(None, description="Girard's dynamic variant (absent: the static trigger)")

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, v: str) -> str:
        return built_in_or_plugin(v, TRIGGER_KINDS, "trigger.kind", "module:function")

    @field_validator("sigma")
    @classmethod
    def _sigma_open_unit(cls, v: float) -> float:
        if not 0.0 < v < 1.0:
            raise ValueError(f"sigma must be in (0, 1), got {v}")
        return v

    @field_validator("mu")
    @classmethod
    def _mu_nonnegative(cls, v):
        if v != "theory" and not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"mu must be 'theory' or a number >= 0, got {v}")
        return v

    @model_validator(mode="after")
    def _extras(self):
        extra = dict(self.model_extra or {})
        if extra and self.kind in TRIGGER_KINDS:
            known = [n for n in type(self).model_fields]
            name = sorted(extra)[0]
            close = difflib.get_close_matches(name, known, n=1)
            raise ValueError(f"unknown key 'trigger.{name}'"
                             + (f" (did you mean 'trigger.{close[0]}'?)" if close else
                                f" for the built-in trigger {self.kind!r} (its keys: {', '.join(known)})"))
        for name, value in extra.items():  # a plug-in's parameters: plain numbers (its parameter vector)
            if value.__class__ not in (int, float) or not math.isfinite(value):
                raise ValueError(f"trigger.{name} = {value!r}: a plug-in's parameters are numbers")
        if self.dynamic is not None and self.kind in ("always", "periodic"):
            raise ValueError(f"dynamic needs a trigger with a level (estimation_error, lyapunov or a "
                             f"plug-in), not {self.kind!r}")
        return self

    def plugin_values(self) -> dict:
        """The table's keys that are a plug-in's own (every key that is not one of the built-in kinds')."""
        return dict(self.model_extra or {})

    def plugin_given(self) -> dict:
        """What a plug-in's parameters are taken from: its own keys, and the built-in kinds' numbers (a plug-in
        may declare ``sigma``, ``delta_bar`` ...: it gets the table's values, or their defaults)."""
        shared = {name: float(getattr(self, name)) for name in SHARED_WITH_PLUGINS}
        return {**shared, **self.plugin_values()}


class BurstModel(_Strict):
    """Gilbert-Elliott bursty loss: a link is good or bad, its state moves with each broadcast."""

    enter_bad: float = F(ge=0, le=1, description="probability a good link turns bad, per broadcast")
    leave_bad: float = F(ge=0, le=1, description="probability a bad link turns good, per broadcast")
    loss_in_bad: float = F(ge=0, le=1, description="probability a broadcast is lost while the link is bad")


class LinkParams(_Strict):
    """A link's model (docs/guide/faults.md): delay, jitter, loss."""

    delay_steps: int | None = F(None, ge=0, description="delay [steps] (0: usable in the step it is sent)")
    delay_ms: float | None = F(None, ge=0, description="delay [ms], rounded to steps (instead of delay_steps)")
    jitter_steps: int = F(0, ge=0, description="extra delay drawn uniformly in 0..jitter_steps [steps]")
    loss: float = F(0.0, ge=0, le=1, description="probability a broadcast is lost on the link")
    burst: BurstModel | None = F(None, description="bursty loss instead of independent loss")


class LinkOverride(LinkParams):
    """``[[network.links]]``: one link's own model."""

    from_: int = F(alias="from", ge=1, description="the sender, 1..N")
    to: int = F(ge=1, description="the receiver, 1..N")
    jitter_steps: int | None = F(None, ge=0, description="as network.jitter_steps, for this link [steps]")
    loss: float | None = F(None, ge=0, le=1, description="as network.loss, for this link")


class NetworkModel(LinkParams):
    """``[network]``: every link's model (docs/guide/faults.md), with per-link overrides."""

    links: list[LinkOverride] = F([], description="links with a model of their own")


class FaultModel(_Strict):
    """``[[faults]]``: a fault in simulated time (docs/guide/faults.md), on the links, an agent, an actuator or a real host."""

    kind: Literal["cut", "partition", "crash", "actuator", "host_down", "host_partition"] = F(
        description="cut (a link), partition (groups), crash (an agent's process), actuator (a robot's input), "
                    "host_down, host_partition (real hosts, etswarm launch --hosts)")
    from_: int | None = F(None, alias="from", ge=1, description="cut: the sender, 1..N")
    to: int | None = F(None, ge=1, description="cut: the receiver, 1..N")
    groups: list[list[int]] | None = F(None, description="partition: the groups of robots (or hosts) cut apart")
    robot: int | None = F(None, ge=1, description="crash, actuator: the robot, 1..N")
    start: float | None = F(None, ge=0, description="when the fault starts [s]")
    end: float | None = F(None, ge=0, description="when it ends [s] (default: with the run)")
    at: float | None = F(None, ge=0, description="crash: when the agent's process dies [s]")
    restart: float | None = F(None, ge=0, description="crash: when a fresh agent starts [s] (default: never)")
    policy: Literal["hold", "last"] = F("hold", description="crash: the robot holds still, or keeps its last input")
    host: int | None = F(None, ge=1, description="host_down: the host, 1..K")
    bias: list[Annotated[float, Field(ge=-1e6, le=1e6)]] | None = F(
        None, description="actuator: added to the applied input [m/s], one value per dimension")
    gain: float | None = F(None, ge=0, le=1e3, description="actuator: the applied input is scaled by this")
    stuck: bool | None = F(None, description="actuator: the robot stops moving")


class DeploymentLinks(_Strict):
    """``[deployment.links]``: every host's uplink (a ``tc`` token bucket)."""

    rate: str | None = F(None, pattern=r"^[0-9]+(\.[0-9]+)?(bit|kbit|mbit|gbit|bps|kbps|mbps)$",
                         description="the uplink's rate, as tc writes it (100mbit)")
    limit: str | None = F(None, pattern=r"^[0-9]+(b|kb|mb)$", description="the queue, as tc writes it (64kb) [bytes]")


class DeploymentModel(_Strict):
    """``[deployment]``: the run's processes on hosts (``etswarm launch --hosts``), and its links' timing."""

    hosts: Annotated[int, Field(ge=1, le=99)] | list[list[Annotated[int, Field(ge=1)]]] | None = F(
        None, description="K hosts (robots spread over them), or the robots of each host [[1, 2], [3, 4]]")
    plant: Literal["own", "host1"] = F("own", description="the plant on a host of its own, or on host 1")
    links: DeploymentLinks = F(DeploymentLinks(), description="every host's uplink")
    lease_s: float = F(10.0, gt=0, le=3600, description="Zenoh's link lease: a silent link is dropped after it [s]")
    keep_alive: int = F(4, ge=1, le=100, description="keep-alives sent per lease")
    agent_timeout_s: float = F(10.0, gt=0, le=3600, description="an agent silent this long is declared dead [s]")
    agents_per_process: int = F(1, ge=1, le=1024, description="agents run by each agent process (each still its "
                                "own robot on the wire: its own session, identity and access rules)")
    peer_links: Literal["mesh", "graph"] = F(
        "mesh", description="mesh: every process links to every other (Zenoh's gossip, N(N-1)/2 links); graph: an "
                            "agent links to the plant and its graph neighbours only (a big team)")


class ThresholdModel(_Strict):
    """A detection threshold decaying from ``initial`` to ``floor``: ``floor + (initial - floor) e^{-decay t}``."""

    initial: float = F(gt=0, le=1e6, description="the threshold at t = 0 [m]")
    decay: float = F(ge=0, le=1e6, description="its decay rate [1/s]")
    floor: float = F(gt=0, le=1e6, description="where it ends, above the residual's fault-free level [m]")


class DetectionModel(_Strict):
    """``[detection]``: fault detection and isolation in every agent (:mod:`etswarm.maths.detection`)."""

    threshold: Annotated[float, Field(gt=0, le=1e6)] | ThresholdModel = F(
        ThresholdModel(initial=1.5, decay=1.0, floor=0.025),
        description="on each residual's norm ‖ⁱr_j‖: a constant [m] or {initial, decay, floor}")
    persistence: int = F(20, ge=1, le=10**7, description="consecutive steps above (or below, to clear) [steps]")
    accommodate: bool = F(False, description="a robot that isolates itself cancels its estimated bias")
    accommodation_rate: float = F(2.0, gt=0, le=1e6, description="how fast the bias estimate follows [1/s]")


class PathLossModel(_Strict):
    """``[channel.path_loss]``: log-distance path loss with log-normal shadowing, ``PL(d) = reference_db +
    10 exponent log10(d / reference_m) + X``, X normal with standard deviation ``shadowing_db`` [dB]."""

    exponent: float = F(3.0, gt=0, le=10, description="the path-loss exponent (2 free space, 2.7-4 indoors)")
    reference_db: float = F(40.0, ge=0, le=200, description="the loss at reference_m [dB]")
    reference_m: float = F(1.0, gt=0, le=1e6, description="the reference distance [m]")
    shadowing_db: float = F(0.0, ge=0, le=30, description="log-normal shadowing, a draw per frame and receiver [dB]")


class ChannelModel(_Strict):
    """``[channel]``: the medium the broadcasts share (docs/guide/channel.md). ``links`` is the link model of
    ``[network]``; ``shared`` one broadcast medium for the whole team, measured on its own by ``etswarm channel``."""

    kind: Literal["links", "shared"] = F("links", description="links (independent links, [network]) or shared "
                                                              "(one medium for the team)")
    mac: Literal["slotted_aloha", "csma", "tdma"] = F("csma", description="how the stations share the medium")
    bitrate_bps: float = F(1e6, gt=0, le=1e12, description="the medium's bitrate [bit/s]")
    overhead_bytes: int = F(34, ge=0, le=1_000_000, description="PHY/MAC header and trailer a frame adds to the "
                                                                "estimate message [bytes]")
    p: float = F(0.1, gt=0, le=1, description="slotted_aloha: the probability a backlogged station sends in a slot")
    cw: int = F(32, ge=1, le=1_000_000, description="csma: the contention window, a backoff drawn in [0, cw - 1] "
                                                     "slots")
    slot_s: float = F(20e-6, gt=0, le=10, description="csma: an idle slot [s]")
    difs_s: float = F(50e-6, ge=0, le=10, description="csma: the gap after a busy medium [s]")
    tdma_slot_s: float | None = F(None, gt=0, le=100, description="tdma: a station's slot [s] (default: one "
                                                                  "frame's airtime)")
    queue: int = F(1, ge=1, le=64, description="the frames a robot holds for the medium, sent oldest first; a full "
                                               "queue drops its oldest for a newer estimate (superseded)")
    range_m: float | None = F(None, gt=0, le=1e9, description="a frame is heard within this distance of its "
                                                             "sender [m] (absent: by every robot)")
    path_loss: PathLossModel | None = F(None, description="received power by log-distance path loss and an SINR "
                                                          "threshold instead of a range (absent: range_m)")
    tx_power_dbm: float = F(20.0, ge=-50, le=60, description="with path_loss: each robot's transmit power [dBm]")
    noise_dbm: float = F(-95.0, ge=-200, le=0, description="with path_loss: the receivers' noise floor [dBm]")
    sinr_threshold_db: float = F(10.0, ge=-20, le=60, description="with path_loss: a frame is received when its "
                                                                  "SINR is at least this [dB]")
    modulation: Literal["bpsk", "none"] = F("bpsk", description="with path_loss: bit errors of a received frame, "
                                                                "BPSK over AWGN at its SINR, or none")

    @model_validator(mode="after")
    def _one_propagation(self):
        if self.range_m is not None and self.path_loss is not None:
            raise ValueError("give channel.range_m (a disc) or [channel.path_loss], not both")
        return self


class ScenarioModel(_Strict):
    """A scenario file: the team, its graph, its tasks, its gains, its trigger and its world."""

    name: str = F("scenario", description="names run folders: 1-64 letters, digits, '.', '-' or '_'")
    include: str | None = F(None, description="a scenario file this one starts from (relative to it), its keys "
                                              "overridden by this file's")
    dims: int = F(2, ge=1, le=3, description="n, the space's dimension")
    dt: float = F(description="the step [s]")
    duration: float = F(description="how long the run lasts [s] (K = duration / dt steps, K + 1 samples)")
    seed: int = F(0, ge=0, lt=2**63, description="every random draw of a run comes from it")
    tolerance: float = F(1e-2, gt=0, description='"converged": every final controlled error below this [m]')
    record_every: int | None = F(
        None, ge=1, description="keep every agent's estimate of the team (the (K/every + 1) x N x N x n series of "
                                "timeseries.npz and the recording) every this many steps; default about 100 Hz of "
                                "simulated time (50 Hz from etswarm simulate, the recording's frames), kept sparser "
                                "with a warning where it would pass a quarter of the memory budget; given here, "
                                "such a run is refused instead")
    robots: RobotsModel = F(description="the team's initial state")
    graph: GraphModel = F(GraphModel(), description="who hears whom")
    tasks: TasksModel = F(description="the centroid and formation tasks")
    gains: GainsModel = F(description="the observer's and the controller's gains")
    trigger: TriggerModel = F(TriggerModel(), description="when an agent broadcasts")
    noise: NoiseModel = F(NoiseModel(), description="measurement and actuation noise")
    network: NetworkModel = F(NetworkModel(), description="the link model")
    channel: ChannelModel = F(ChannelModel(), description="the medium the broadcasts share (docs/guide/channel.md)")
    faults: list[FaultModel] = F([], description="faults in simulated time")
    detection: DetectionModel | None = F(None, description="fault detection and isolation (absent: none)")
    deployment: DeploymentModel = F(DeploymentModel(), description="the processes on hosts, the links' timing")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if not NAME.fullmatch(v) or v in (".", ".."):
            raise ValueError(f"name must be a plain name of 1-64 letters, digits, '.', '-' or '_' "
                             f"(it names run folders), got {v!r}")
        return v

    @field_validator("dt")
    @classmethod
    def _dt_positive(cls, v: float) -> float:
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"dt must be > 0 s, got {v}")
        return v

    @field_validator("duration")
    @classmethod
    def _duration_positive(cls, v: float) -> float:
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"duration must be > 0 s, got {v}")
        return v
