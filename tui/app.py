"""`boomstate tui`: a Textual client of a running appliance, over its control socket.

It never runs a filter: it subscribes to snapshots (20 Hz), redraws from the latest one (15
Hz), and sends commands for its keys. When the appliance goes away it says so on screen and
reconnects by itself.
"""

from __future__ import annotations

import asyncio

from rich.text import Text
from textual import work
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.css.query import NoMatches
from textual.widget import Widget
from textual.widgets import Footer, Static

from appliance.core.framing import FrameError, FrameReader, pack
from appliance.core.messages import (
    Command,
    Record,
    ReplayControl,
    Reset,
    SetObserver,
    SetSensors,
    Snapshot,
    encode_command,
)
from tui import format as fmt
from tui.history import History

PARTICLES = (256, 1024, 4096, 16384)
SNAPSHOT_HZ = 20.0
REDRAW_HZ = 15.0


class Plot(Widget):
    """One state over the last half minute."""

    def __init__(self, state: str, **kw):
        super().__init__(**kw)
        self.state = state
        self.hist: History | None = None

    def render(self) -> Text:
        if self.hist is None:
            return Text("")
        w, h = self.content_size.width, self.content_size.height
        return fmt.plot(self.hist, self.state, w, h)


class Crane(Widget):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.snap: Snapshot | None = None

    def render(self) -> Text:
        return fmt.crane(self.snap, self.content_size.width, self.content_size.height)


class BoomstateTui(App):
    """The operator's screen. ``socket_path=None`` runs without a connection (for tests that
    feed snapshots through :meth:`show`)."""

    CSS_PATH = "app.tcss"
    TITLE = "boomstate"
    BINDINGS = [
        Binding("1", "toggle('s1')", "s1"),
        Binding("2", "toggle('s2')", "s2"),
        Binding("3", "toggle('gyro1')", "gyro1"),
        Binding("4", "toggle('gyro2')", "gyro2"),
        Binding("u", "observer('ukf')", "UKF"),
        Binding("p", "observer('pf')", "PF"),
        Binding("plus,equals_sign", "particles(1)", "N+", key_display="+"),
        Binding("minus", "particles(-1)", "N-", key_display="-"),
        Binding("r", "record", "rec"),
        Binding("n", "rotate", "new file"),
        Binding("z", "reset", "reset"),
        Binding("q", "quit", "quit"),
        # replay mode: the appliance runs on a recording
        Binding("space", "replay('toggle')", "pause", show=False),
        Binding("full_stop", "replay('step')", "step", show=False, key_display="."),
        Binding("left_square_bracket", "replay('slower')", "slower", show=False),
        Binding("right_square_bracket", "replay('faster')", "faster", show=False),
        Binding("left", "seek(-5)", "-5 s", show=False),
        Binding("right", "seek(5)", "+5 s", show=False),
    ]

    def __init__(self, socket_path: str | None, **kw):
        super().__init__(**kw)
        self.socket_path = socket_path
        self.hist = History()
        self.snap: Snapshot | None = None
        self.connected = False
        self.reconnects = 0
        self.message = ""
        self.writer: asyncio.StreamWriter | None = None
        self.particles = 1024
        self._id = 0

    def compose(self) -> ComposeResult:
        yield Static(id="top")
        with Horizontal(id="upper"):
            yield Static(id="states")
            yield Crane(id="crane")
        with Horizontal(id="plots"):
            yield Plot("theta1", id="plot1")
            yield Plot("theta2", id="plot2")
        yield Static(id="timing")
        yield Static(id="controls")
        yield Footer()

    def on_mount(self) -> None:
        for p in self.query(Plot):
            p.hist = self.hist
        self.set_interval(1 / REDRAW_HZ, self.redraw)
        if self.socket_path:
            self.connect()
        self.redraw()

    # ---- the connection -------------------------------------------------------------

    @work(exclusive=True, group="connection")
    async def connect(self) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_unix_connection(self.socket_path)
            except OSError as e:
                self.connected = False
                self.message = (f"waiting for the appliance at {self.socket_path} "
                                f"({e.strerror})")
                await asyncio.sleep(0.5)
                continue
            self.writer, self.connected = writer, True
            self.message = "connected" + (f" again (reconnect {self.reconnects})"
                                          if self.reconnects else "")
            frames = FrameReader()
            try:
                writer.write(pack({"cmd": "subscribe", "rate_hz": SNAPSHOT_HZ, "id": 0}))
                while True:
                    data = await reader.read(1 << 16)
                    if not data:
                        raise ConnectionError("the appliance closed the connection")
                    for m in frames.feed(data):
                        self.receive(m)
            except (OSError, ConnectionError, FrameError) as e:
                self.message = f"lost the appliance ({e}); reconnecting"
            finally:  # also when the app quits and cancels this worker
                self.connected, self.writer = False, None
                writer.close()
            self.reconnects += 1
            await asyncio.sleep(0.5)

    def receive(self, m: dict) -> None:
        if m.get("type") == "snapshot":
            try:
                self.show(Snapshot.from_wire(m))
            except ValueError as e:  # an appliance of another version
                self.message = f"cannot read the appliance's snapshot: {e}"
        elif m.get("type") == "reply" and m.get("id"):
            self.message = (f"{m.get('cmd')}: ok" if m.get("ok")
                            else f"{m.get('cmd')}: {m.get('error')}")

    def show(self, snap: Snapshot) -> None:
        """Take a snapshot (from the socket, or from a test)."""
        self.snap = snap
        self.hist.add(snap)

    def send(self, command: Command) -> None:
        if self.writer is None:
            self.message = f"{command.cmd}: not connected"
            return
        self._id += 1
        self.writer.write(pack({**encode_command(command), "id": self._id}))

    # ---- drawing ----------------------------------------------------------------------

    def redraw(self) -> None:
        try:
            self._redraw()
        except NoMatches:  # the screen is being torn down (quitting)
            pass

    def _redraw(self) -> None:
        s = self.snap
        state = ("● live" if self.connected else "○ offline") if self.socket_path else "—"
        top = Text.assemble(("boomstate ", "bold"), f"{state}  ")
        if s and s.replay is not None:
            top.append(fmt.replay_line(s.replay) + f"  seq {s.seq}  ", "bold magenta")
        elif s:
            top.append(f"{s.source}  t {s.t_ns / 1e9:8.1f} s  seq {s.seq}  ")
            if not s.health["healthy"]:
                top.append(f"unhealthy: {s.health['reason']}  ", "bold red")
        top.append(self.message, "italic")
        self.query_one("#top", Static).update(top)
        if not s:
            return
        self.query_one("#states", Static).update(fmt.state_table(s, self.hist))
        crane = self.query_one("#crane", Crane)
        crane.snap = s
        crane.refresh()
        for pid, state in (("#plot1", "theta1"), ("#plot2", "theta2")):
            p = self.query_one(pid, Plot)
            p.border_title = fmt.plot_title(self.hist, state)
            p.refresh()
        self.query_one("#timing", Static).update(fmt.timing(s))
        self.query_one("#controls", Static).update(fmt.controls(s, self.particles))

    # ---- actions ----------------------------------------------------------------------

    def action_toggle(self, channel: str) -> None:
        if not self.snap:
            return
        on = dict(self.snap.sensors)
        on[channel] = not on[channel]
        self.send(SetSensors(",".join(c for c, v in on.items() if v) or "none"))

    def action_observer(self, kind: str) -> None:
        if kind == "pf":
            self.send(SetObserver("pf", particles=self.particles))
        else:
            self.send(SetObserver("ukf"))

    def action_particles(self, step: int) -> None:
        i = PARTICLES.index(self.particles) if self.particles in PARTICLES else 1
        self.particles = PARTICLES[min(max(i + step, 0), len(PARTICLES) - 1)]
        if self.snap and self.snap.observer["observer"] == "pf":
            self.action_observer("pf")
        else:
            self.message = f"PF with {self.particles} particles on [p]"

    def action_record(self) -> None:
        recording = bool(self.snap and self.snap.recording.get("recording"))
        self.send(Record("stop" if recording else "start"))

    def action_rotate(self) -> None:
        self.send(Record("rotate"))

    def action_reset(self) -> None:
        self.send(Reset())

    def action_replay(self, action: str) -> None:
        self.send(ReplayControl(action))

    def action_seek(self, seconds: int) -> None:
        self.send(ReplayControl("seek_by", float(seconds)))
