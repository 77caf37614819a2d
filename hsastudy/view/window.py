"""The participant's window (pygame-ce): `camera.render`'s picture, frame after frame.

Two uses. During `run --view` the window is its own process (`ParticipantView`) that reads the
running trial's pose from the run's `status.StatusBoard` (shared memory) at the view's frame
rate and writes the space bar back into it (the loop reads it as the inspect button: see
`inputs.KeyboardInspect`); the loop never waits for it. `play_log` plays a logged trial back:
space pauses, left/right seek 5 s, up/down double or halve the speed, Home restarts, Esc or q
ends. The window never shows the condition, nor anything that tells the conditions apart.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import time

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from hsastudy.board import StatusBoard
from hsastudy.errors import HsaStudyError
from hsastudy.study.layout import Layout
from hsastudy.view.camera import Camera, LoggedFlight, render

NO_DISPLAY = (
    "it needs a display (DISPLAY or WAYLAND_DISPLAY; a virtual one: xvfb-run, or "
    "SDL_VIDEODRIVER=dummy to draw into nothing); pictures without one: hsastudy view snapshot"
)
HEADLESS = ("offscreen", "dummy")  # SDL's video drivers that show nothing
OPEN_TIMEOUT_S = 30.0  # the view's process: started, its kernels loaded, its window open
PAUSED_TEXT = "paused - device lost"
BETWEEN_TEXT = "please wait"
SEEK_S = 5.0
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


class Window:
    """One pygame window showing the camera's pictures (camera.width_px x height_px)."""

    def __init__(self, camera: Camera, title: str = "hsastudy"):
        import pygame

        self.pg = pygame
        try:
            pygame.display.init()
            pygame.font.init()
            self.screen = pygame.display.set_mode((camera.width_px, camera.height_px))
        except pygame.error as exc:
            raise HsaStudyError(f"cannot open the view's window ({exc}): {NO_DISPLAY}") from None
        driver = pygame.display.get_driver()
        if driver in HEADLESS and os.environ.get("SDL_VIDEODRIVER") != driver:
            pygame.display.quit()  # SDL fell back to drawing into memory: nobody would see it
            raise HsaStudyError(f"no display to open the view's window on: {NO_DISPLAY}")
        pygame.display.set_caption(title)
        self.camera = camera
        self.buffer = np.zeros((camera.width_px, camera.height_px, 3), np.uint8)
        self.font = pygame.font.Font(None, max(24, camera.height_px // 18))
        self.small = pygame.font.Font(None, max(18, camera.height_px // 30))
        self.frames = 0

    def draw(self, layout: Layout | None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
             inspected=(),
             overlay: str | None = None, corner: str | None = None) -> None:  # fmt: skip
        """One frame: the picture at pose (x m, y m, yaw rad), or a blank one without a layout;
        overlay: a message across the middle; corner: a line at the top left."""
        pg = self.pg
        if layout is None:
            self.buffer[:] = (40, 40, 40)
        else:
            x, y, yaw = pose
            render(self.camera, layout, x, y, yaw, inspected, out=self.buffer)
        pg.surfarray.blit_array(self.screen, self.buffer)
        if overlay:
            text = self.font.render(overlay, True, (255, 255, 255))
            box = text.get_rect(center=self.screen.get_rect().center).inflate(40, 24)
            shade = pg.Surface(box.size, pg.SRCALPHA)
            shade.fill((0, 0, 0, 170))
            self.screen.blit(shade, box)
            self.screen.blit(text, text.get_rect(center=box.center))
        if corner:
            self.screen.blit(self.small.render(corner, True, (255, 255, 255)), (12, 10))
        pg.display.flip()
        self.frames += 1

    def close(self) -> None:
        self.pg.display.quit()


def space_bar(events, board: StatusBoard) -> None:
    """Write the space bar's presses and whether it is held into the board (pygame events)."""
    import pygame

    for e in events:
        if e.type == pygame.KEYDOWN and e.key == pygame.K_SPACE:
            board.set("key_presses", board.get("key_presses") + 1)
            board.set("key_down", 1.0)
        elif e.type == pygame.KEYUP and e.key == pygame.K_SPACE:
            board.set("key_down", 0.0)


def _participant_window(
    board_name: str, layouts, errors, parent_pid: int, camera: Camera, fps: float
):
    """The view's process: leaves Ctrl-C to the run, ends with it or when the board closes.
    Why the window could not open goes to `errors` (the run says it, as its error)."""
    from hsastudy.workers import end_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent_pid)
    board = StatusBoard(board_name)
    try:
        window = Window(camera, "hsastudy - participant view")
    except HsaStudyError as exc:
        errors.put(str(exc))
        board.set("view_state", -1.0)
        board.close()
        return
    board.set("view_state", 1.0)
    known: dict[int, Layout] = {}
    period = 1.0 / fps
    first = None
    try:
        next_frame = time.perf_counter()
        while not board.get("closing"):
            while not layouts.empty():
                gen, layout = layouts.get()
                known[gen] = Layout.from_dict(layout)
            space_bar(window.pg.event.get(), board)  # (a close request is ignored: the
            snap = board.read()  # operator ends the run)
            layout = known.get(snap.trial)
            if layout is None or snap.ended:
                window.draw(layout, (snap.x_m, snap.y_m, snap.yaw_rad), snap.inspected_targets,
                            overlay=BETWEEN_TEXT)  # fmt: skip
            else:
                n = len(layout.targets)
                window.draw(layout, (snap.x_m, snap.y_m, snap.yaw_rad), snap.inspected_targets,
                            overlay=PAUSED_TEXT if snap.paused else None,
                            corner=f"targets {snap.inspected}/{n}")  # fmt: skip
            if first is None:
                first = time.perf_counter()
            elif window.frames > 1:
                board.set("view_fps", (window.frames - 1) / (time.perf_counter() - first))
            next_frame += period
            wait = next_frame - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                next_frame = time.perf_counter()
    finally:
        window.close()
        board.close()


class ParticipantView:
    """The participant's window during a run, in its own process: a reader of the run's
    `status.TrialBoard` (announce, close)."""

    def __init__(self, board: StatusBoard, camera: Camera, fps: float):
        ctx = multiprocessing.get_context("spawn")
        self.board = board
        self.layouts = ctx.Queue()
        errors = ctx.Queue()
        self._process = ctx.Process(
            target=_participant_window,
            args=(board.name, self.layouts, errors, os.getpid(), camera, fps),
            daemon=True,
        )
        self._process.start()
        deadline = time.monotonic() + OPEN_TIMEOUT_S
        while board.get("view_state") == 0 and self._process.is_alive():
            if time.monotonic() > deadline:
                break
            time.sleep(0.02)
        if board.get("view_state") != 1:
            try:
                why = errors.get(timeout=1.0)
            except queue.Empty:
                why = (
                    f"it did not open within {OPEN_TIMEOUT_S:g} s"
                    if self._process.is_alive()
                    else f"its process ended (exit code {self._process.exitcode})"
                )
            errors.close()
            self.close()
            raise HsaStudyError(f"the participant's view did not open: {why}; nothing was run")
        errors.close()

    def announce(self, generation: int, record: dict) -> None:
        self.layouts.put((generation, record["layout"]))

    def keys(self) -> tuple[int, bool]:
        """(space-bar presses so far, held now): for `inputs.KeyboardInspect`."""
        return int(self.board.get("key_presses")), bool(self.board.get("key_down"))

    def frames_per_second(self) -> float:
        """The window's frame rate so far (frames per second since its first frame)."""
        return self.board.get("view_fps")

    def close(self) -> None:
        """(The board says closing first: `TrialBoard.close`.)"""
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=1.0)
        self.layouts.close()


def play_log(log, camera: Camera, fps: float, on_frame=None) -> int:
    """Play a trial log (`mcaplog.TrialLog`) back in a window until Esc, q or the window is
    closed; returns the frames drawn. on_frame(k): called with the tick index shown, each frame
    (a live stream of the playback)."""
    import pygame

    if not log.n_ticks:
        raise HsaStudyError("the log holds no ticks: nothing to play")
    flight = LoggedFlight(log.trial, log.ticks, log.events)
    t_s = flight.t_s
    window = Window(camera, "hsastudy - playback")
    t, speed, playing = float(t_s[0]), 1.0, True
    last = time.perf_counter()
    try:
        while True:
            for e in pygame.event.get():
                if e.type == pygame.QUIT or (e.type == pygame.KEYDOWN and e.key in
                                              (pygame.K_ESCAPE, pygame.K_q)):  # fmt: skip
                    return window.frames
                if e.type == pygame.KEYDOWN:
                    t, speed, playing = _playback_key(e.key, t, speed, playing, t_s)
            now = time.perf_counter()
            if playing:
                t = min(float(t_s[-1]), t + (now - last) * speed)
            last = now
            k, pose, seen = flight.frame(t)
            if on_frame is not None:
                on_frame(k)
            state = "" if playing else ", paused"
            over = t >= float(t_s[-1])  # the last frame: how the trial ended, in words
            window.draw(flight.layout, pose, seen, overlay=flight.ending if over else None,
                        corner=f"{t:6.1f} s of {t_s[-1]:.1f} s, x{speed:g}{state}")  # fmt: skip
            time.sleep(max(0.0, 1.0 / fps - (time.perf_counter() - now)))
    finally:
        window.close()


def _playback_key(key, t: float, speed: float, playing: bool, t_s) -> tuple[float, float, bool]:
    import pygame

    i = SPEEDS.index(speed) if speed in SPEEDS else 2
    if key == pygame.K_SPACE:
        playing = not playing
    elif key == pygame.K_RIGHT:
        t = min(float(t_s[-1]), t + SEEK_S)
    elif key == pygame.K_LEFT:
        t = max(float(t_s[0]), t - SEEK_S)
    elif key == pygame.K_UP:
        speed = SPEEDS[min(len(SPEEDS) - 1, i + 1)]
    elif key == pygame.K_DOWN:
        speed = SPEEDS[max(0, i - 1)]
    elif key == pygame.K_HOME:
        t = float(t_s[0])
    return t, speed, playing
