"""The live AR window (glfw + moderngl): the pipeline's AR frames on screen, with keys and mouse
to switch presets and views and to place the pieces.

glfw is used for the window: it is a thin ctypes wrapper whose wheel carries the library, gives a
plain GL context that moderngl attaches to (`moderngl.create_context()`), and has key and mouse
callbacks; moderngl-window would add a resource system we do not need, pyglet its own GL layer.

Keys: 1-6 method presets (RM REG4 REG8 ART1 ART4 ART8), D cycle debug views (AR / side by side /
sample pattern / shading maps / virtual mask), R reset the reconstruction, SPACE start/stop
recording, S screenshot, L export the current light (environment maps, game-engine SH, JSON),
TAB select the next piece, H hide/show the selected piece, arrows move it on the floor, Q/E
rotate it, ESC quit. Mouse: left click puts the selected piece on the floor under the cursor,
left drag moves it, right drag rotates it.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import glfw
import moderngl
import numpy as np

from app.capture import ClockedFrames, ThreadGrabber
from app.display import no_display
from app.hud import env_inset, hud, inset_width
from app.lightfile import LightRecords, light_record, write_envmap
from app.paths import DEMO_SCENE, LIVE_OUT
from app.pipeline import Pipeline
from app.render import outputs
from app.runs import summarise
from core.config import PRESET_ORDER, Config
from core.io.recordings import RecordingWriter
from core.scene.placement import floor_frame
from core.scene.spec import load_scene_spec

DEBUG_VIEWS = ("ar", "side-by-side", "samples", "shading", "mask")
#: the window opens at least this wide (the image scaled up, aspect kept) unless the screen is
#: smaller, pixels: a 320x240 recording would otherwise be a thumbnail.
MIN_WINDOW_WIDTH = 960
#: share of the screen the window may take at most.
SCREEN_SHARE = 0.9


def window_size(image_size: tuple[int, int], screen: tuple[int, int] | None = None) -> tuple[int, int]:
    """(width, height) the window opens at for an image of image_size: scaled (aspect kept) to at
    least MIN_WINDOW_WIDTH wide, then down to SCREEN_SHARE of the screen (width, height) when known."""
    w, h = image_size
    k = max(1.0, MIN_WINDOW_WIDTH / w)
    if screen is not None and screen[0] > 0 and screen[1] > 0:
        k = min(k, SCREEN_SHARE * screen[0] / w, SCREEN_SHARE * screen[1] / h)
    return max(1, round(w * k)), max(1, round(h * k))


def letterbox(image_size: tuple[int, int], window: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x, y, width, height) of the image scaled to fit the window with its aspect kept, centred
    (x, y from the window's top left), pixels."""
    iw, ih = image_size
    ww, wh = window
    k = min(ww / iw, wh / ih)
    w, h = max(1, round(iw * k)), max(1, round(ih * k))
    return (ww - w) // 2, (wh - h) // 2, w, h

_QUAD = """
#version 330
#if defined VERTEX_SHADER
in vec2 in_pos;
out vec2 uv;
void main() { uv = vec2(in_pos.x * 0.5 + 0.5, 0.5 - in_pos.y * 0.5); gl_Position = vec4(in_pos, 0.0, 1.0); }
#elif defined FRAGMENT_SHADER
uniform sampler2D image;
in vec2 uv;
out vec4 colour;
void main() { colour = vec4(texture(image, uv).rgb, 1.0); }
#endif
"""


def _glfw_description(e: Exception) -> str:
    """GLFWError "(65550) b'X11: Failed to open display :99'" -> "X11: Failed to open display :99"."""
    text = str(e)
    for q in ("b'", 'b"'):
        if q in text:
            return text.split(q, 1)[1].rstrip("'\"")
    return text


class LiveApp:
    """The window, the pipeline and the input handling. `frame()` runs one iteration."""

    def __init__(self, cfg: Config, source, scene=DEMO_SCENE, poses="track", size=None, visible=True,
                 hud_in_captures=False):
        """size : window (width, height), default `window_size` of the image on this screen;
        hud_in_captures : screenshots are the window as shown, HUD included, at window size
        (default: the AR image alone at the recording's size)."""
        glfw.ERROR_REPORTING = "raise"  # the reason into the one-line error, not a warning
        try:
            if not glfw.init():
                raise no_display("glfw could not initialise")
        except glfw.GLFWError as e:
            raise no_display(f"glfw could not initialise ({_glfw_description(e)})") from None
        finally:
            glfw.ERROR_REPORTING = "warn"
        self.glfw = glfw
        w, h = source.intrinsics.width, source.intrinsics.height
        self.image_size = (w, h)
        self.win_size = tuple(size) if size else window_size((w, h), _screen_size(glfw))
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.VISIBLE, glfw.TRUE if visible else glfw.FALSE)
        self.window = glfw.create_window(*self.win_size, "probeless-ar", None, None)
        if not self.window:
            glfw.terminate()
            raise no_display("glfw could not open a window with an OpenGL 3.3 core context")
        glfw.make_context_current(self.window)
        glfw.swap_interval(0)
        self.ctx = moderngl.create_context()
        self.cfg = cfg
        self.source = source
        self.pipe = Pipeline(cfg, source.intrinsics, load_scene_spec(scene), poses=poses,
                             render=True, ctx=self.ctx)
        vs, fs = (_QUAD.strip().replace("#version 330", f"#version 330\n#define {s}", 1)
                  for s in ("VERTEX_SHADER", "FRAGMENT_SHADER"))
        self.prog = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4")
        self.vao = self.ctx.vertex_array(self.prog, [(self.ctx.buffer(quad), "2f", "in_pos")])
        self.tex = None  # the window's image (AR image scaled + HUD), remade when the window resizes
        self.fbo = None
        self.hud_in_captures = hud_in_captures
        self.view = 0
        self.selected = 0
        self.recording = None
        self.last = None
        self.last_display = None  # the frame's view at the recording's size, no HUD
        self.last_window = None  # what the window shows: the view letterboxed + the HUD
        self.fps = None
        self.screenshots: list[str] = []
        self.exports: list[str] = []
        #: screenshots go to out_root/screenshots, light exports to out_root/light
        self.out_root = Path(LIVE_OUT)
        self._drag = None
        glfw.set_key_callback(self.window, self._on_key_cb)
        glfw.set_mouse_button_callback(self.window, self._on_mouse_cb)
        glfw.set_cursor_pos_callback(self.window, self._on_cursor_cb)

    # ------------------------------------------------------------ input
    def _on_key_cb(self, window, key, scancode, action, mods):
        if action in (self.glfw.PRESS, self.glfw.REPEAT):
            self.on_key(key)

    def on_key(self, key) -> None:
        g = self.glfw
        if g.KEY_1 <= key <= g.KEY_6:
            self.pipe.set_method(PRESET_ORDER[key - g.KEY_1])
        elif key == g.KEY_D:
            self.view = (self.view + 1) % len(DEBUG_VIEWS)
        elif key == g.KEY_R:
            self.pipe.reset()
        elif key == g.KEY_S:
            self.screenshot()
        elif key == g.KEY_L:
            self.export_light()
        elif key == g.KEY_SPACE:
            self.toggle_recording()
        elif key == g.KEY_TAB and self.pipe.scene is not None:
            self.selected = (self.selected + 1) % max(1, len(self.pipe.scene.objects))
        elif key == g.KEY_H and self._obj() is not None:
            self._obj().visible = not self._obj().visible
        elif key in (g.KEY_LEFT, g.KEY_RIGHT, g.KEY_UP, g.KEY_DOWN):
            d = {g.KEY_LEFT: (-0.05, 0), g.KEY_RIGHT: (0.05, 0), g.KEY_UP: (0, 0.05), g.KEY_DOWN: (0, -0.05)}[key]
            self.move_selected(*d)
        elif key in (g.KEY_Q, g.KEY_E):
            self.rotate_selected(np.radians(10 if key == g.KEY_Q else -10))
        elif key == g.KEY_ESCAPE:
            g.set_window_should_close(self.window, True)

    def _obj(self):
        sc = self.pipe.scene
        if sc is None or not sc.objects:
            return None
        return sc.objects[self.selected % len(sc.objects)]

    def _floor_axes(self):
        fl = self.pipe.floor
        if fl is None or self.last is None:
            return None
        return floor_frame(fl.normal, np.zeros(3), self.last.world_from_camera)

    def move_selected(self, right: float, forward: float) -> None:
        o, F = self._obj(), self._floor_axes()
        if o is None or F is None:
            return
        o.world_from_object[:3, 3] += F[:3, 0] * right + F[:3, 2] * forward
        self.pipe.piece_moved()

    def rotate_selected(self, angle: float) -> None:
        o = self._obj()
        if o is None or self.pipe.floor is None:
            return
        n = np.asarray(self.pipe.floor.normal, float)
        K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
        o.world_from_object[:3, :3] = R @ o.world_from_object[:3, :3]
        self.pipe.piece_moved()

    def window_to_image(self, x: float, y: float) -> tuple[float, float]:
        """Window coordinates (glfw cursor, from the top left) -> image pixel coordinates through
        the letterbox (the cursor may be in the borders: coordinates outside the image)."""
        bx, by, bw, bh = letterbox(self.image_size, self.win_size)
        return (x - bx) * self.image_size[0] / bw, (y - by) * self.image_size[1] / bh

    def floor_hit(self, x: float, y: float):
        """World point on the floor under window pixel (x, y), or None."""
        fl = self.pipe.floor
        if fl is None or self.last is None:
            return None
        intr = self.source.intrinsics
        u, v = self.window_to_image(x, y)
        T = self.last.world_from_camera
        d = T[:3, :3] @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
        c = T[:3, 3]
        n = np.asarray(fl.normal, float)
        den = n @ d
        if abs(den) < 1e-9:
            return None
        t = (fl.offset - n @ c) / den
        return c + t * d if t > 0 else None

    def place_selected_at(self, x: float, y: float) -> None:
        o, p = self._obj(), self.floor_hit(x, y)
        if o is not None and p is not None:
            o.world_from_object[:3, 3] = p
            self.pipe.piece_moved()

    def _on_mouse_cb(self, window, button, action, mods):
        x, y = self.glfw.get_cursor_pos(window)
        if action == self.glfw.PRESS:
            self._drag = (button, x, y)
            if button == self.glfw.MOUSE_BUTTON_LEFT:
                self.place_selected_at(x, y)
        else:
            self._drag = None

    def _on_cursor_cb(self, window, x, y):
        if self._drag is None:
            return
        button, x0, y0 = self._drag
        if button == self.glfw.MOUSE_BUTTON_LEFT:
            self.place_selected_at(x, y)
        elif button == self.glfw.MOUSE_BUTTON_RIGHT:
            self.rotate_selected((x - x0) * 0.01)
        self._drag = (button, x, y)

    # ------------------------------------------------------------ actions
    def screenshot(self, path=None, hud: bool | None = None) -> str:
        """Key S: the current view as PNG (default out_root/screenshots/<time>.png). Without the
        HUD (hud None: unless the app was asked for it, hud_in_captures): the view at the
        recording's size; with it: the window as shown, read back from the GL framebuffer."""
        stamp = f"probeless-{time.strftime('%Y%m%d-%H%M%S')}-{len(self.screenshots)}.png"
        path = Path(path or self.out_root / "screenshots" / stamp)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.hud_in_captures if hud is None else hud:
            w, h = self.fbo.size  # the frame shown in the window (moderngl cannot read ctx.screen)
            raw = self.fbo.read(components=3)
            img = np.frombuffer(raw, np.uint8).reshape(h, w, 3)[::-1]
        else:
            img = self.last_display
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        self.screenshots.append(str(path))
        return str(path)

    def export_light(self, out_dir=None) -> str | None:
        """The light of the last frame for other tools (key L): app.lightfile.write_envmap's files
        (equirect and cube maps, EXR + PNG; envmap_engines.json for Unity and three.js; up = the
        floor's normal once found) and light.json (that frame, docs/DESIGN.md), into out_dir
        (default out_root/light/<time>). Returns the folder, None before the first frame."""
        if self.last is None:
            return None
        stamp = f"probeless-{time.strftime('%Y%m%d-%H%M%S')}-{len(self.exports)}"
        out = Path(out_dir or self.out_root / "light" / stamp)
        floor = self.pipe.floor.normal if self.pipe.floor is not None else self.pipe.gravity_up
        write_envmap(self.last.light.sh, out, floor)
        records = LightRecords(self.pipe.poses)
        records.frames.append(light_record(self.last))  # the live world is the JSON's frame
        records.write(out / "light.json", self.pipe.method.name)
        self.exports.append(str(out))
        return str(out)

    def toggle_recording(self) -> None:
        if self.recording is None:
            out = self.out_root / "recordings" / f"live-{time.strftime('%Y%m%d-%H%M%S')}"
            self.recording = RecordingWriter(out, self.source.intrinsics, sensor="probeless live")
        else:
            self.recording.close()
            self.recording = None

    # ------------------------------------------------------------ loop
    def display_image(self, res) -> np.ndarray:
        """The frame's view (AR image or a debug view) at the recording's size, no HUD."""
        view = DEBUG_VIEWS[self.view]
        img = res.ar_image
        if view == "side-by-side":
            both = outputs.side_by_side(res.camera_image, res.ar_image)
            h, w = res.ar_image.shape[:2]
            img = np.zeros_like(res.ar_image)
            img[: h // 2] = cv2.resize(both, (w, h // 2))
        elif view == "samples":
            img = outputs.sample_pattern_view(res.camera_image, res.transfer)
        elif view == "shading":
            maps = self.pipe.renderer.shading_maps()
            img = outputs.shading_view(maps["full"], maps["known"])
        elif view == "mask":
            img = outputs.mask_view(res.camera_image, res.virtual_mask, color=(255, 0, 255))
        return img

    def window_image(self, res, img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """What the window shows at size (width, height): the view `img` scaled into the letterbox
        (black borders), the HUD drawn on top at window resolution."""
        x, y, w, h = letterbox(self.image_size, size)
        out = np.zeros((size[1], size[0], 3), np.uint8)
        interp = cv2.INTER_LINEAR if w >= img.shape[1] else cv2.INTER_AREA
        out[y : y + h, x : x + w] = cv2.resize(img, (w, h), interpolation=interp)
        fl = self.pipe.floor.normal if self.pipe.floor is not None else None
        view = DEBUG_VIEWS[self.view]
        return hud(out, res, f"{self.pipe.method.name} [{view}]", self.fps,
                   env_inset(res.light, inset_width(size[0]), fl), up=fl)

    def frame(self, rgbd) -> None:
        t0 = time.perf_counter()
        if self.pipe.renderer is not None:  # the shading view shows the maps everywhere
            self.pipe.renderer.upsample_region = DEBUG_VIEWS[self.view] != "shading"
        res = self.pipe.step(rgbd)
        self.last = res
        if self.recording is not None:
            self.recording.write(rgbd)
        img = self.display_image(res)
        self.last_display = img
        w, h = self.glfw.get_framebuffer_size(self.window)
        self.win_size = self.glfw.get_window_size(self.window)
        shown = self.window_image(res, img, (w, h))
        self.last_window = shown
        if self.fbo is None or self.fbo.size != (w, h):
            self.fbo = self.ctx.simple_framebuffer((w, h), components=3)
            self.tex = self.ctx.texture((w, h), 3)
            self.tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # one texel per pixel
        self.tex.write(np.ascontiguousarray(shown).tobytes())
        self.fbo.use()
        self.ctx.viewport = (0, 0, w, h)
        self.tex.use(0)
        self.vao.render(mode=5)  # TRIANGLE_STRIP
        self.ctx.copy_framebuffer(self.ctx.screen, self.fbo)
        self.glfw.swap_buffers(self.window)
        self.glfw.poll_events()
        dt = time.perf_counter() - t0
        self.fps = 1.0 / dt if self.fps is None else 0.8 * self.fps + 0.2 / dt

    def should_close(self) -> bool:
        return bool(self.glfw.window_should_close(self.window))

    def close(self) -> None:
        if self.recording is not None:
            self.recording.close()
        self.pipe.close()
        self.glfw.destroy_window(self.window)
        self.glfw.terminate()


def run_window(cfg: Config, source, scene=DEMO_SCENE, start=0, count=None, realtime=True,
               poses="track", loop=True, hud_in_captures=False) -> dict:
    """Run the window over a frame source until closed (or the frames end without loop);
    hud_in_captures: screenshots show the HUD (LiveApp)."""
    app = LiveApp(cfg, source, scene=scene or DEMO_SCENE, poses=poses, hud_in_captures=hud_in_captures)
    mss, states, ends = [], [], []
    try:
        if realtime and _has_len(source):
            # a recording at its recorded pace: the frame due now is read on demand, the ones
            # skipped over are never decoded
            frames = ClockedFrames(source, start=start, count=count, loop=loop)
        elif _has_len(source):
            frames = source.frames(start=start, count=count, loop=loop)
        else:
            # a live sensor: capture apart from processing; stale frames dropped
            frames = ThreadGrabber(source.frames())
        for rgbd in frames:
            app.frame(rgbd)
            mss.append(app.last.ms)
            states.append(app.last.state)
            ends.append(time.perf_counter())
            if app.should_close():
                break
    finally:
        app.close()
    return summarise(mss, states, app.last.light if app.last else None,
                     {"schedule": cfg.schedule,
                      "screenshots": ", ".join(app.screenshots) or "none",
                      "light_exports": ", ".join(app.exports) or "none"}, frame_ends=ends)


def _screen_size(g) -> tuple[int, int] | None:
    """The primary monitor's work area (width, height), None when glfw cannot say."""
    try:
        mon = g.get_primary_monitor()
        if not mon:
            return None
        area = g.get_monitor_workarea(mon)
        return (area[2], area[3]) if area[2] > 0 and area[3] > 0 else None
    except Exception:  # noqa: BLE001 - a window manager without work areas: no cap
        return None


def _has_len(source) -> bool:
    try:
        return len(source) > 0
    except TypeError:
        return False
