"""`boomstate tui`: a Textual client of a running appliance, over its control socket.

It never runs a filter: it subscribes to snapshots (10 Hz), redraws from the latest one (10
Hz), and sends commands for its keys. When the appliance goes away it says so on screen and
reconnects by itself.
"""

from __future__ import annotations

import asyncio
import os
import time

from textual import work
from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import Screen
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
from tui import doubt
from tui import format as fmt
from tui.crane import crane_canvas, legend
from tui.help import KEYS, HelpScreen
from tui.history import STATES, WINDOWS_S, History
from tui.panel import StripLines, TextPanel
from tui.plots import StatePlot, title
from tui.plots import legend as plot_legend

PARTICLES = (256, 1024, 4096, 16384)
#: as often as it redraws: a snapshot it never draws costs the appliance its building on the
#: control thread, where the estimator waits for the interpreter meanwhile
SNAPSHOT_HZ = 10.0
REDRAW_HZ = 10.0
#: the screen's niceness: on a small edge computer it shares the cores with the estimator, and
#: a late frame costs nothing where a late estimate does (Linux: the calling thread's, so an
#: appliance started in this process before, as replay --tui does, keeps its own)
NICE = 10
#: below this the layout cannot hold the panels: a message instead
MIN_SIZE = (80, 24)
#: from this height a second plot shows the other joint's same state
TWO_PLOTS_HEIGHT = 34
#: the second plot's state beside the first's
PARTNER = {"theta1": "theta2", "theta2": "theta1", "omega1": "omega2", "omega2": "omega1"}


class Crane(StripLines):
    """The crane picture, drawn once per snapshot shown (``show``) and handed to Textual as
    strips, line by line."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self._box: tuple | None = None  # the picture's world box (crane.steady_box)

    def show(self, snap: Snapshot) -> None:
        w, h = self.content_size.width, self.content_size.height
        if w <= 0 or h <= 0:
            return
        cv = crane_canvas(snap.pose, (snap.unknowns or {}).get("payload_kg"), w, h,
                          self._box)
        self._box = cv.box
        self.show_strips(cv.strips(), w)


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
        Binding("s", "next_state", "state"),
        Binding("w", "next_window", "window"),
        Binding("question_mark", "help", "help", key_display="?"),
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
        self.state = STATES[0]  # the plotted state
        self.window_s = WINDOWS_S[0]
        self.redraws = 0  # screens drawn from a snapshot (the bench's redraw rate)
        self.redrawn_s = (0.0, 0.0)  # when the first and the last of them were drawn
        self._id = 0
        self._loop: asyncio.AbstractEventLoop | None = None  # the app's, once it runs
        self._stop_asked = False
        self._shown: dict = {}  # what each panel shows now (_put)

    def stop_soon(self) -> None:
        """Quit at the event loop's next turn, or as soon as the app is up. Safe from a signal
        handler, which runs between any two bytecodes, Textual's own included: exiting (or
        raising) there, in the middle of Textual starting up, left its writer's queue stuck
        and the process running after its terminal was gone."""
        self._stop_asked = True
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.exit)

    def run(self, *args, **kw):
        """Run the screen at a lower priority than the estimator (NICE)."""
        try:
            os.nice(NICE)
        except OSError:  # not allowed here: the screen runs as it is
            pass
        return super().run(*args, **kw)

    def compose(self) -> ComposeResult:
        yield TextPanel(id="top")
        with Vertical(id="main"):
            with Horizontal(id="body"):
                with Vertical(id="left"):
                    yield TextPanel(id="states")
                    yield StatePlot(id="plot1")
                    yield StatePlot(id="plot2")
                with Vertical(id="right"):
                    yield Crane(id="crane")
                    yield TextPanel(id="doubt")
            yield TextPanel(id="timing")
            yield TextPanel(id="controls")
        yield Static(id="small")
        yield Footer()

    def on_mount(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self._stop_asked:  # asked before the loop ran (stop_soon)
            self.exit()
        self.query_one("#states").border_title = "states"
        self.query_one("#doubt").border_title = "doubt"
        self.query_one("#crane").border_title = "crane"
        self.set_interval(1 / REDRAW_HZ, self.redraw)
        if self.socket_path:
            self.connect()
        self.fit(self.size.width, self.size.height)
        self.redraw()

    def on_resize(self, event) -> None:
        self.fit(event.size.width, event.size.height)

    def fit(self, width: int, height: int) -> None:
        """The layout for the terminal's size: a second plot when tall enough, a message
        instead of a broken layout below MIN_SIZE."""
        small = width < MIN_SIZE[0] or height < MIN_SIZE[1]
        main = self.screen_stack[0]  # the panels' screen, also while help is open over it
        main.set_class(small, "small")
        main.set_class(height >= TWO_PLOTS_HEIGHT, "tall")
        self.query_one("#small", Static).update(
            f"boomstate needs a terminal of at least {MIN_SIZE[0]}x{MIN_SIZE[1]} "
            f"(this one is {width}x{height}); q quits" if small else "")

    def get_system_commands(self, screen: Screen):
        """The command palette: every action of the keys, by name, beside Textual's own."""
        yield from super().get_system_commands(screen)
        for b in self.BINDINGS:
            key = b.key_display or b.key.split(",")[0]
            what = next((w for k, w in KEYS if key in k.split() or k == key), b.description)
            yield SystemCommand(f"{b.description} [{key}]", what,
                                lambda a=b.action: self.run_action(a))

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

    def _fit_states(self, panel: Widget, lines: int) -> None:
        """The state table's panel as tall as its lines (the crane's 4 states and up to 7
        unknowns with all four sensors), within what leaves the plots their least height:
        at its stylesheet's 9 rows (11 tall) the unknowns past the fourth were cut off."""
        tall = self.screen_stack[0].has_class("tall")
        least = 11 if tall else 9
        room = self.size.height - 4 - 7 * (2 if tall else 1)  # top, timing, controls; plots
        rows = max(least, min(lines + 2, room))
        if self._shown.get((panel.id, "height")) != rows:
            self._shown[(panel.id, "height")] = rows
            panel.styles.height = rows

    def _put(self, widget: Widget, attr: str, value) -> None:
        """Set a panel's content (``attr`` "content") or border title only when it changed:
        either repaints the whole panel, and most of a frame's cost is repainting."""
        key = (widget.id, attr)
        if key in self._shown and self._shown[key] == value:
            return
        self._shown[key] = value
        if attr == "content":
            widget.update(value)
        else:
            setattr(widget, attr, value)

    def _redraw(self) -> None:
        s = self.snap
        # every panel has a fixed size: no layout pass per redraw (it re-renders the screen)
        self._put(self.query_one("#top", TextPanel), "content",
                  fmt.header(s, self.socket_path, self.connected, self.message))
        if not s:
            return
        self.redraws += 1
        self.redrawn_s = (self.redrawn_s[0] or time.monotonic(), time.monotonic())
        # the numbers every other frame (5 Hz, faster than they can be read); the plots and
        # the crane, which move, every frame
        numbers = self.redraws % 2 == 1
        if numbers:
            st = self.query_one("#states", TextPanel)
            table = fmt.state_table(s, self.hist, st.content_size.width)
            self._fit_states(st, table.plain.count("\n") + 1)
            self._put(st, "content", table)
        crane = self.query_one("#crane", Crane)
        self._put(crane, "border_subtitle", legend(s.pose))
        crane.show(s)
        tall = self.screen_stack[0].has_class("tall")
        for pid, state in (("#plot1", self.state), ("#plot2", PARTNER[self.state])):
            p = self.query_one(pid, StatePlot)
            if pid == "#plot2" and not tall:
                continue
            self._put(p, "border_title", title(state, self.window_s))
            self._put(p, "border_subtitle", plot_legend(s.sensors, state))
            p.show(self.hist, state, self.window_s, s.sensors)
        if numbers:
            d = self.query_one("#doubt", TextPanel)
            self._put(d, "content",
                      doubt.doubt_panel(s, self.hist, max(d.content_size.width, 20)))
            self._put(self.query_one("#timing", TextPanel), "content", fmt.timing(s))
        self._put(self.query_one("#controls", TextPanel), "content",
                  fmt.controls(s, self.particles))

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

    def action_next_state(self) -> None:
        self.state = STATES[(STATES.index(self.state) + 1) % len(STATES)]
        self.redraw()

    def action_next_window(self) -> None:
        self.window_s = WINDOWS_S[(WINDOWS_S.index(self.window_s) + 1) % len(WINDOWS_S)]
        self.redraw()

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def action_seek(self, seconds: int) -> None:
        self.send(ReplayControl("seek_by", float(seconds)))
