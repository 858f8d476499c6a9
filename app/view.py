"""A session's view: its scene and GUI panel in one browser tab (viser's per-client API).

Every callback only enqueues a command on the session's queue; ``draw`` runs in the session
thread and moves the scene. Slow widgets (text, timeline, plot, recordings) refresh at a
lower rate than the character.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import plotly.graph_objects as go

from app import commands as cmd
from app.jobs import JobRunner, submit_mp4
from app.scene import CharacterView, add_ground, add_world, follow, set_camera

PANEL_HZ = 5.0  # refresh rate of text and timeline
PLOT_HZ = 1.0
"""The foot-contact plot at most once a second: a new figure costs ~5 ms of the interpreter
(plotly), and walking lands a foot twice a second in each session."""
LISTED_RECORDINGS = 8  # the newest recordings the panel links to
FOOT_COLORS = {"left": "#d6604d", "right": "#4393c3"}
HOTKEYS = {"arrowleft": (-90.0, "from the left"), "arrowright": (90.0, "from the right"),
           "arrowup": (180.0, "from the front"), "arrowdown": (0.0, "from behind")}  # push direction from facing


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def contact_figure(points: list[tuple[str, float, float, float]],
                   training: tuple[str, list[tuple[str, float, float, float]]] | None = None) -> go.Figure:
    """Touchdowns since the last push in the character frame at the push (x forward, y left),
    over the landings the checkpoint learnt from after the nearest push condition, if given."""
    fig = go.Figure()
    if training is not None:
        label, pts = training
        for foot, color in FOOT_COLORS.items():
            xs = [x for f, x, _, _ in pts if f == foot]
            ys = [y for f, _, y, _ in pts if f == foot]
            fig.add_trace(go.Scatter(x=[-y for y in ys], y=xs, mode="markers", name=f"{label} ({foot})",
                                     marker={"color": color, "size": 12, "opacity": 0.18}))
    for foot, color in FOOT_COLORS.items():
        xs = [x for f, x, _, _ in points if f == foot]
        ys = [y for f, _, y, _ in points if f == foot]
        # Plotted with forward up and left to the left: the view from above, behind the character.
        fig.add_trace(go.Scatter(x=[-y for y in ys], y=xs, mode="markers", name=f"{foot} foot",
                                 marker={"color": color, "size": 7}))
    fig.add_trace(go.Scatter(x=[0], y=[0], mode="markers", name="pelvis at the push",
                             marker={"color": "black", "symbol": "x", "size": 8}))
    fig.update_layout(margin={"l": 30, "r": 10, "t": 10, "b": 30}, height=260, showlegend=True,
                      legend={"orientation": "h", "y": -0.2}, xaxis={"title": "right (m)", "range": [-1.75, 1.75]},
                      yaxis={"title": "forward (m)", "range": [-1.0, 2.5], "scaleanchor": "x"})
    return fig


class SessionView:
    """The scene (character, reference ghost, push arrow) and, when ``gui`` is given, the panel."""

    def __init__(self, scene, gui=None, camera=None, *, api_url: str = "", captions: list[str] | None = None,
                 prefix: str = "", atomic=None, jobs: JobRunner | None = None) -> None:
        self.scene, self.gui, self.camera, self.prefix = scene, gui, camera, prefix
        # The owner's atomic() (a client's or the server's): one tick's updates leave as one batch,
        # waking the websocket thread once instead of once per body.
        self.atomic = atomic or contextlib.nullcontext
        self.api_url = api_url.rstrip("/")
        self.captions = captions or []
        self._panel_at = 0.0
        self._plot_version, self._plot_at = -1, 0.0
        self.scene_every = 1  # draw the scene every n-th tick (the server sets 2 when crowded)
        self.prompt_error = ""
        self.ghost_shown = True
        self._ticks = 0
        self._recordings_mtime: int | None = None  # the recordings folder's mtime when last listed
        self._recordings: list[dict] = []
        self._recordings_version: tuple | None = None
        self.jobs = jobs  # where MP4 renders run (the server's); without it the panel offers none
        self.w: dict = {}

    # ----------------------------------------------------------------------------- build
    def build(self, session) -> None:
        if self.camera is not None:
            set_camera(self.camera)
        world = f"{self.prefix}/world"
        self.world = add_world(self.scene, world)
        add_ground(self.scene, prefix=world)
        model = session.sim.env.model if session.sim.physics else session.sim.model
        self.character = CharacterView.add(self.scene, model, prefix=f"{world}/character")
        self.ghost = CharacterView.add(self.scene, model, prefix=f"{world}/reference", ghost=True)
        self.arrow = self.scene.add_arrows(f"{world}/push", points=np.array([[[-0.7, 0.0, 0.0], [-0.05, 0.0, 0.0]]]),
                                           colors=(220, 50, 40), shaft_radius=0.025, head_radius=0.06,
                                           head_length=0.15, visible=False)
        if self.gui is not None:
            self._build_gui(session)
            self.character.on_click(lambda e: self._clicked(session, e))

    def _build_gui(self, s) -> None:
        gui, q, w = self.gui, s.commands, self.w

        def user(fn):  # programmatic updates (the session moving a widget) arrive with client None
            return lambda e: None if e.client is None else fn(e.target.value)

        with gui.add_folder("Session"):
            w["info"] = gui.add_markdown("")
            if len(s.checkpoints) > 1:
                w["checkpoint"] = gui.add_dropdown("Checkpoint", tuple(s.checkpoints), initial_value=s.checkpoint)
                w["checkpoint"].on_update(user(lambda v: q.put(cmd.UseCheckpoint(v))))
            w["clip"] = gui.add_dropdown("Clip", tuple(s.sim.clips), initial_value=s.sim.clip)
            w["timeline"] = gui.add_slider("Clip time (s)", min=0.0, max=round(s.sim.duration, 2), step=0.01,
                                           initial_value=0.0)
            w["paused"] = gui.add_checkbox("Pause", initial_value=False)
            w["step"] = gui.add_button("Single step")
            w["speed"] = gui.add_slider("Speed", min=0.1, max=2.0, step=0.1, initial_value=1.0)
            w["follow"] = gui.add_checkbox("Follow the character", initial_value=True)
            w["reset"] = gui.add_button("Reset")
            w["upload"] = gui.add_upload_button("Upload a clip (.bvh, .npz)", hint="bring your own motion: the "
                                                "character tracks it (a checkpoint that tracks any reference)")
            w["upload_info"] = gui.add_markdown("")
        w["clip"].on_update(user(lambda v: q.put(cmd.Reset(v))))
        w["timeline"].on_update(user(lambda v: q.put(cmd.Seek(float(v)))))
        w["paused"].on_update(user(lambda v: q.put(cmd.Pause(bool(v)))))
        w["step"].on_click(lambda _: q.put(cmd.Step()))
        w["speed"].on_update(user(lambda v: q.put(cmd.Speed(float(v)))))
        w["reset"].on_click(lambda _: q.put(cmd.Reset()))
        w["upload"].on_upload(lambda e: q.put(cmd.Upload(e.target.value.name, e.target.value.content)))

        with gui.add_folder("Push"):
            gui.add_markdown("Click the character to push its pelvis along your view; "
                             "Shift + arrow keys push from the left, right, front or behind.")
            w["direction"] = gui.add_slider("Direction (deg from facing)", min=-180, max=180, step=15,
                                            initial_value=90)
            w["fraction"] = gui.add_slider("Force (% body weight)", min=5, max=40, step=1, initial_value=15)
            w["duration"] = gui.add_slider("Duration (s)", min=0.1, max=1.0, step=0.05, initial_value=0.3)
            w["push"] = gui.add_button("Push the pelvis")
        w["push"].on_click(lambda _: q.put(self._push(float(w["direction"].value), relative=True)))
        for key, (deg, words) in HOTKEYS.items():
            gui.add_command(f"Push {words}", hotkey=key, modifier="shift").on_trigger(
                lambda _, deg=deg: q.put(self._push(deg, relative=True)))

        with gui.add_folder("Prompt"):
            w["prompt"] = gui.add_text("Prompt", initial_value="", hint="e.g. a person dances")
            if self.captions:
                w["suggest"] = gui.add_dropdown("Suggestions", ("(pick one)", *self.captions),
                                                initial_value="(pick one)")
                w["suggest"].on_update(user(lambda v: None if v == "(pick one)" else q.put(cmd.Prompt(v))))
            w["prompt_info"] = gui.add_markdown("")
        w["prompt"].on_update(user(lambda v: self._typed(q, v)))

        with gui.add_folder("Foot contacts"):
            w["plot"] = gui.add_plotly(contact_figure([]), aspect=1.0)
            w["clear"] = gui.add_button("Clear")
        w["clear"].on_click(lambda _: q.put(cmd.ClearContacts()))

        with gui.add_folder("Recording"):
            w["record"] = gui.add_button("Start recording", color="red")
            w["record_info"] = gui.add_markdown("")
            if self.jobs is not None:
                w["render"] = gui.add_button("Render the newest as MP4")
                w["render"].on_click(lambda _: self._render_newest(s.store))
            w["recordings"] = gui.add_markdown("")
        w["record"].on_click(lambda _: q.put(cmd.Record(w["record"].label.startswith("Start"))))

    def _push(self, direction_deg: float, *, relative: bool) -> cmd.Push:
        return cmd.Push(direction_deg, self.w["fraction"].value / 100.0, float(self.w["duration"].value), relative)

    def _typed(self, q, text: str) -> None:
        try:
            q.put(cmd.Prompt(cmd.validate_prompt(text).text, settle=0.4))
            self.prompt_error = ""
        except ValueError as e:  # not applied; the panel says why next to the prompt in use
            self.prompt_error = str(e)

    def _render_newest(self, store) -> None:
        """Queue the MP4 render of the newest recording (a job off the session thread)."""
        if self._recordings:
            submit_mp4(self.jobs, store, self._recordings[0]["id"])

    def _clicked(self, session, event) -> None:
        d = np.asarray(event.ray_direction, dtype=float)
        if np.hypot(d[0], d[1]) < 1e-6:  # looking straight down: no horizontal direction
            return
        session.commands.put(self._push(float(np.degrees(np.arctan2(d[1], d[0]))), relative=False))

    # ----------------------------------------------------------------------------- draw
    @property
    def panel_period(self) -> float:
        """Seconds between the panel's refreshes: 1 / PANEL_HZ, stretched as the scene's rate is
        on a crowded server (the panel and the contact plot were a fifth of its work with 8 tabs)."""
        return self.scene_every / PANEL_HZ

    @property
    def plot_period(self) -> float:
        """Seconds between the contact plot's redraws (at most; only when a foot lands)."""
        return self.scene_every / PLOT_HZ

    def draw(self, s) -> None:
        with self.atomic():
            self._draw(s)

    def _draw(self, s) -> None:
        self._ticks += 1
        if s.paused or self._ticks % self.scene_every == 0:
            self._draw_scene(s)
        now = time.perf_counter()
        if self.gui is not None and now - self._panel_at >= self.panel_period:
            self._panel_at = now
            self._draw_panel(s)

    def _draw_scene(self, s) -> None:
        p = s.pose
        follow_on = self.w["follow"].value if "follow" in self.w else True
        follow(self.world, p.body_pos[0] if follow_on else np.zeros(3))
        self.character.update(p.body_pos, p.body_quat)
        if self.ghost_shown != s.sim.has_reference:  # a text policy has no reference to show
            self.ghost_shown = s.sim.has_reference
            self.ghost.set_visible(self.ghost_shown)
        if self.ghost_shown and (self._ticks % (2 * self.scene_every) == 0 or s.paused):  # the ghost at half rate
            self.ghost.update(p.ref_body_pos, p.ref_body_quat)
        pushing = bool(np.any(p.push_force))
        if pushing:
            self.arrow.position = p.body_pos[0]
            self.arrow.wxyz = _yaw_quat(float(np.arctan2(p.push_force[1], p.push_force[0])))
        if self.arrow.visible != pushing:
            self.arrow.visible = pushing

    def _draw_panel(self, s) -> None:
        w = self.w
        now = time.perf_counter()
        ms = s.stage_ms
        behind = (f"  \n**Behind real time** (below {s.config.behind_below:g}): the machine is too busy, "
                  "the character moves in slow motion" if s.behind else "")
        w["info"].content = (
            f"**{s.checkpoint}** · session `{s.id}`  \n"
            f"real-time factor {s.rtf:.2f} · policy {ms.get('policy', 0):.1f} ms · "
            f"{1 / s.sim.dt:.0f} Hz control{' · **fallen**' if s.pose.fallen else ''}{behind}")
        if w["upload_info"].content != s.upload_note:
            w["upload_info"].content = s.upload_note
        if tuple(w["clip"].options) != tuple(s.sim.clips):
            w["clip"].options = tuple(s.sim.clips)
        if w["clip"].value != s.sim.clip:
            w["clip"].value = s.sim.clip
        if abs(w["timeline"].max - round(s.sim.duration, 2)) > 1e-6:
            w["timeline"].max = round(s.sim.duration, 2)
        w["timeline"].value = round(min(s.pose.clip_time, w["timeline"].max), 2)
        if "checkpoint" in w and w["checkpoint"].value != s.checkpoint:
            w["checkpoint"].value = s.checkpoint
        if "suggest" in w:
            options = ("(pick one)", *s.prompt_suggestions(self.captions))
            if tuple(w["suggest"].options) != options:  # another checkpoint: its own captions
                w["suggest"].options = options
        shown = s.prompt_in_effect or "(none)"
        uses = "" if s.uses_prompt else " — this checkpoint does not take prompts (it is recorded)"
        error = f"  \nNot applied: {self.prompt_error}" if self.prompt_error else ""
        taken = s.sim.prompt_taken_as
        heard = f" — taken as its nearest training caption: **{taken}**" if taken and taken != shown else ""
        rival = s.sim.prompt_rivals() if s.sim.uses_prompt else None
        if rival is not None:
            heard += (f"  \nAmbiguous: it nearly asked for **{rival[0]}** (only {rival[1]:.2f} behind in the text "
                      "encoder); say more to pick one")
        w["prompt_info"].content = f"Current prompt: **{shown}**{heard}{uses}{error}"
        if s.contacts.version != self._plot_version and now - self._plot_at >= self.plot_period:
            self._plot_version, self._plot_at = s.contacts.version, now
            w["plot"].figure = contact_figure(s.contacts.points, s.training_contacts())
        recording = s.recorder is not None
        w["record"].label = "Stop recording" if recording else "Start recording"
        w["record_info"].content = (f"Recording: {s.recorder.steps} steps" if recording else
                                    "Not recording")
        mtime = s.store.root.stat().st_mtime_ns  # the folder changes when a recording is saved or removed
        if mtime != self._recordings_mtime:
            self._recordings_mtime = mtime
            self._recordings = [r for r in s.store.list() if "error" not in r][:LISTED_RECORDINGS]
        videos = tuple(self._video_state(s.store, r["id"]) for r in self._recordings)
        if (mtime, videos) != self._recordings_version:
            self._recordings_version = (mtime, videos)
            w["recordings"].content = self._recordings_markdown(self._recordings, videos)

    def _video_state(self, store, recording_id: str) -> str:
        """The MP4 of a recording, as the panel says it: its link, its render's progress, or ""."""
        url = f"{self.api_url}/api/recordings/{recording_id}?format=mp4"
        if store.video(recording_id) is not None:
            return f"[mp4]({url})"
        job = self.jobs.latest("mp4", recording_id) if self.jobs is not None else None
        if job is None:
            return ""
        if job.status == "failed":
            return f"mp4 failed: {job.error}"
        return f"mp4 {job.status} {100 * job.progress:.0f} %"

    def _recordings_markdown(self, recordings: list[dict], videos: tuple[str, ...]) -> str:
        if not recordings:
            return "No recordings yet."
        lines = []
        for r, video in zip(recordings, videos):
            base = f"{self.api_url}/api/recordings/{r['id']}"
            lines.append(f"- `{r['id']}` {r['steps']} steps: [npz]({base}?format=npz) · [bvh]({base}?format=bvh)"
                         + (f" · {video}" if video else ""))
        return "\n".join(lines)
