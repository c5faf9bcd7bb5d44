"""The 3D viewport: the face mesh with its normal map (GLSL 3.3 core), camera, light and picking.

Input for drawing is handled by `tablet.PenInput` (an event filter); this widget only owns the
camera (right-drag orbit, middle-drag pan, wheel zoom), the light (Shift- or Alt-drag) and the
GL resources. The result texture and the stroke overlay are updated by sub-rectangle
(`update_result(output, box)`, `update_stroke_overlay(image, box)`); the split A/B view shows
the original map left of a draggable divider and the result right of it; `pick(x, y)` reads
the UV under a widget point from an offscreen float framebuffer.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

import numpy as np
from PySide6.QtCore import QPointF, QSize, Qt, Signal
from PySide6.QtGui import (
    QImage,
    QMatrix4x4,
    QMouseEvent,
    QSurfaceFormat,
    QVector3D,
    QVector4D,
    QWheelEvent,
)
from PySide6.QtOpenGL import (
    QOpenGLBuffer,
    QOpenGLFramebufferObject,
    QOpenGLFramebufferObjectFormat,
    QOpenGLShader,
    QOpenGLShaderProgram,
    QOpenGLTexture,
    QOpenGLVersionFunctionsFactory,
    QOpenGLVersionProfile,
    QOpenGLVertexArrayObject,
)
from PySide6.QtOpenGLWidgets import QOpenGLWidget

SHADERS = Path(__file__).with_name("shaders")

GL_FLOAT = 0x1406
GL_TRIANGLES = 0x0004
GL_RGBA = 0x1908
GL_RGBA32F = 0x8814
GL_DEPTH_TEST = 0x0B71
GL_COLOR_BUFFER_BIT = 0x4000
GL_DEPTH_BUFFER_BIT = 0x0100
GL_UNPACK_ALIGNMENT = 0x0CF5

VERTEX_FLOATS = 15  # position 3, normal 3, dP/du 3, dP/dv 3, uv 2, coverage 1
ATTRIBUTES = ((0, 0, 3), (1, 3, 3), (2, 6, 3), (3, 9, 3), (4, 12, 2), (5, 14, 1))  # location, offset, size

SKIN = (0.72, 0.52, 0.44)
BACKGROUND_TOP = (0.20, 0.21, 0.24)
BACKGROUND_BOTTOM = (0.07, 0.07, 0.08)
FRAME_FILL = 0.55  # the home view's face takes this fraction of the viewport's height
SPLIT_GRAB_PX = 6.0  # a left press this close to the split divider drags it


def gl_format() -> QSurfaceFormat:
    """The surface format the viewport needs: OpenGL 3.3 core with a depth buffer."""
    fmt = QSurfaceFormat()
    fmt.setVersion(3, 3)
    fmt.setProfile(QSurfaceFormat.OpenGLContextProfile.CoreProfile)
    fmt.setDepthBufferSize(24)
    return fmt


class Camera:
    """Orbit camera around a target: yaw/pitch in degrees, distance, vertical field of view."""

    def __init__(self) -> None:
        self.home = (0.0, 0.0, 4.3, QVector3D(0.0, 0.05, 0.0))  # yaw, pitch, distance, target
        self.reset()

    def reset(self) -> None:
        """Back to the home view (framing the face, see `frame`)."""
        self.yaw, self.pitch, self.distance, target = self.home
        self.target = QVector3D(target)
        self.fov = 30.0

    def frame(self, centre, normal, size: float, depth: float = 0.0) -> None:
        """Make the home view face the face: turned about the vertical (faces are upright, y up as in
        glTF) towards `normal`, at `centre`, far enough that a face `size` across whose front lies
        `depth` before the centre fills `FRAME_FILL` of the height."""
        yaw = math.degrees(math.atan2(-float(normal[0]), float(normal[2])))
        distance = depth + 0.5 * size / (FRAME_FILL * math.tan(math.radians(self.fov / 2.0)))
        self.home = (yaw, 0.0, distance, QVector3D(*(float(x) for x in centre)))
        self.reset()

    def view(self) -> QMatrix4x4:
        m = QMatrix4x4()
        m.translate(0.0, 0.0, -self.distance)
        m.rotate(self.pitch, 1.0, 0.0, 0.0)
        m.rotate(self.yaw, 0.0, 1.0, 0.0)
        m.translate(-self.target)
        return m

    def projection(self, aspect: float) -> QMatrix4x4:
        m = QMatrix4x4()
        m.perspective(self.fov, aspect, 0.01 * self.distance, 20.0 * self.distance)
        return m


class Viewport(QOpenGLWidget):
    """Normal-mapped face rendering with a UV picking pass."""

    camera_changed = Signal()
    light_changed = Signal()
    gl_failed = Signal(str)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.setFormat(gl_format())
        self.setMinimumSize(320, 240)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setAttribute(Qt.WidgetAttribute.WA_TabletTracking, True)
        self.camera = Camera()
        self.light_azimuth = 100.0  # degrees in the image plane, 90 = from above
        self.light_polar = 65.0  # degrees from the view axis: large = grazing
        self.show_result = True
        self.show_overlay = False
        self.show_strokes = True
        self.split: float | None = None  # divider position as a fraction of the width; None = no split
        self.frame_times: deque[float] = deque(maxlen=240)
        self.ready = False
        self._gl = None
        self._mesh_data: np.ndarray | None = None
        self._vertex_count = 0
        self._mesh_uploaded = False
        self._pending_maps: dict[str, np.ndarray] = {}
        self._maps: dict[str, np.ndarray] = {}
        self._overlay_image: QImage | None = None
        self._strokes_image: np.ndarray | None = None
        self._pending_overlay: QImage | None = None
        self._pending_strokes: np.ndarray | None = None
        self._textures: dict[str, QOpenGLTexture] = {}
        self._pick_fbo: QOpenGLFramebufferObject | None = None
        self._pick_dirty = True
        self._pick_image: np.ndarray | None = None  # the UV pass read back once per camera change
        self._drag: tuple[Qt.MouseButton, QPointF, bool | str] | None = None  # button, last point, light/"split"

    # ---- content -------------------------------------------------------------------

    def set_mesh(self, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, normals: np.ndarray,
                 tangent_u: np.ndarray, tangent_v: np.ndarray, coverage: np.ndarray | None = None) -> None:
        """The mesh to show, with per-vertex normals and UV tangents (dP/du, dP/dv) and where the
        maps cover it (`facemaps.vertex_coverage`; None: everywhere). Uncovered parts are shaded
        without the maps and are not picked."""
        cover = np.ones(len(vertices)) if coverage is None else np.asarray(coverage, dtype=np.float64)
        data = np.concatenate([vertices, normals, tangent_u, tangent_v, uv, cover[:, None]], axis=1)
        # unindexed triangles: PySide6's glDrawElements cannot take a buffer offset
        self._mesh_data = np.ascontiguousarray(data[np.asarray(faces).reshape(-1)], dtype=np.float32)
        self._vertex_count = len(self._mesh_data)
        self._mesh_uploaded = False
        self._pick_dirty = True
        self.update()

    def clear_mesh(self) -> None:
        """Show no mesh (a face with maps only: it is drawn on in the 2D map view)."""
        self._mesh_data = None
        self._vertex_count = 0
        self._mesh_uploaded = False
        self._pick_dirty = True
        self.update()

    def set_maps(self, original: np.ndarray, result: np.ndarray) -> None:
        """Full normal maps `(N, N, 3)`: the face as loaded and the current result (kept by
        reference, to upload again into a new GL context)."""
        self._maps = {"original": original, "result": result}
        self._pending_maps = dict(self._maps)
        self.update()

    def update_result(self, output: np.ndarray, box: tuple[int, int, int, int] | None) -> None:
        """Upload the sub-rectangle `box = (r0, r1, c0, c1)` of the current result map."""
        if box is None:
            return
        tex = self._textures.get("result")
        self._maps["result"] = output
        if tex is None or "result" in self._pending_maps:
            self._pending_maps["result"] = output
        else:
            r0, r1, c0, c1 = box
            self.makeCurrent()
            _upload(tex, output[r0:r1, c0:c1], c0, r0)
            self.doneCurrent()
        self.update()

    def set_overlay(self, image: QImage | None) -> None:
        """An RGBA image in map layout (row 0 = v 1) blended over the face; None hides it."""
        self.show_overlay = image is not None
        if image is not None:
            self._pending_overlay = self._overlay_image = image.convertToFormat(QImage.Format.Format_RGBA8888)
        self.update()

    def set_stroke_overlay(self, image: np.ndarray) -> None:
        """The whole stroke overlay, RGBA uint8 `(N, N, 4)` in map layout (kept by reference)."""
        self._pending_strokes = self._strokes_image = image
        self.update()

    def update_stroke_overlay(self, image: np.ndarray, box: tuple[int, int, int, int] | None) -> None:
        """Upload the sub-rectangle `box = (r0, r1, c0, c1)` of the stroke overlay."""
        if box is None:
            return
        tex = self._textures.get("strokes")
        self._strokes_image = image
        if tex is None or self._pending_strokes is not None or tex.width() != image.shape[1]:
            self._pending_strokes = image
        else:
            r0, r1, c0, c1 = box
            self.makeCurrent()
            _upload_rgba(tex, image[r0:r1, c0:c1], c0, r0)
            self.doneCurrent()
        self.update()

    def set_show_strokes(self, on: bool) -> None:
        self.show_strokes = bool(on)
        self.update()

    def set_split(self, fraction: float | None) -> None:
        """Split A/B view: original left of `fraction` of the width, result right of it; None = off."""
        self.split = None if fraction is None else min(max(float(fraction), 0.0), 1.0)
        self.update()

    def split_hit(self, x: float) -> bool:
        """Whether widget x (logical pixels) is on the split divider."""
        return self.split is not None and abs(x - self.split * self.width()) <= SPLIT_GRAB_PX

    def set_show_result(self, on: bool) -> None:
        """Show the result (True) or the original normal map (False)."""
        self.show_result = bool(on)
        self.update()

    def set_light(self, azimuth: float, polar: float) -> None:
        """Light direction: `azimuth` in the image plane (90 = from above), `polar` from the view axis."""
        self.light_azimuth = float(azimuth) % 360.0
        self.light_polar = float(min(max(polar, 0.0), 89.0))
        self.light_changed.emit()
        self.update()

    def reset_camera(self) -> None:
        self.camera.reset()
        self._camera_moved()

    def frame_face(self, centre, normal, size: float, depth: float = 0.0) -> None:
        """Home view on a face (`facemaps.face_view`), and go there."""
        self.camera.frame(centre, normal, size, depth)
        self._camera_moved()

    def release_gl(self) -> None:
        """Free the GL resources while the context still exists: before the window closes, and when
        Qt replaces the context (the widget moved to another window: a dock floated or docked).
        The mesh, maps and overlays are kept and uploaded again into the next context."""
        if self._gl is None:
            return
        self.makeCurrent()
        for tex in self._textures.values():
            tex.destroy()
        self._textures = {}
        self._pick_fbo = None
        self._pick_image = None
        self._vbo.destroy()
        self._vao.destroy()
        self._empty_vao.destroy()
        for program in (self._face, self._picker, self._background):
            program.deleteLater()
        self.doneCurrent()
        self._gl = None
        self.ready = False
        self._mesh_uploaded = False
        self._pick_dirty = True
        self._pending_maps = dict(self._maps)
        self._pending_overlay = self._overlay_image
        self._pending_strokes = self._strokes_image

    # ---- picking -------------------------------------------------------------------

    def pick(self, x: float, y: float) -> tuple[float, float] | None:
        """UV of the mesh under widget point (x, y) in logical pixels, or None off the mesh.

        The picking pass is rendered and read back whole when the camera or size changed, so picks
        while drawing are lookups that never stall the GL pipeline."""
        texel = self._pick_texel(x, y)
        if texel is None or not (0.0 <= texel[0] <= 1.0 and 0.0 <= texel[1] <= 1.0):
            return None
        return float(texel[0]), float(texel[1])

    def pick_point(self, x: float, y: float) -> np.ndarray | None:
        """The mesh's surface point (its own frame) under widget point (x, y), or None off the mesh:
        the picking pass's depth un-projected through the camera."""
        texel = self._pick_texel(x, y)
        if texel is None:
            return None
        ratio = self.devicePixelRatioF()
        w, h = int(self.width() * ratio), int(self.height() * ratio)
        px, py = int(x * ratio) + 0.5, h - int(y * ratio) - 0.5
        ndc = QVector4D(2.0 * px / w - 1.0, 2.0 * py / h - 1.0, 2.0 * float(texel[2]) - 1.0, 1.0)
        point = self._matrices(w, h)[0].inverted()[0].map(ndc)
        return np.array([point.x(), point.y(), point.z()]) / point.w()

    def project(self, points: np.ndarray) -> np.ndarray:
        """Widget points (logical pixels) of mesh-frame points `(K, 3)`, `(K, 2)`; NaN behind the camera."""
        w, h = max(self.width(), 1), max(self.height(), 1)
        mvp = self._matrices(w, h)[0]
        out = np.full((len(points), 2), np.nan)
        for k, p in enumerate(np.asarray(points, dtype=np.float64)):
            clip = mvp.map(QVector4D(float(p[0]), float(p[1]), float(p[2]), 1.0))
            if clip.w() > 1e-9:
                out[k] = ((clip.x() / clip.w() + 1.0) * 0.5 * w, (1.0 - clip.y() / clip.w()) * 0.5 * h)
        return out

    def _pick_texel(self, x: float, y: float) -> np.ndarray | None:
        """(u, v, depth, 1) of the picking pass under widget point (x, y), or None off the mesh."""
        if self._gl is None or not self._mesh_uploaded:
            return None
        ratio = self.devicePixelRatioF()
        w, h = int(self.width() * ratio), int(self.height() * ratio)
        px, py = int(x * ratio), int(h - 1 - y * ratio)
        if not (0 <= px < w and 0 <= py < h):
            return None
        self.makeCurrent()
        try:
            if self._pick_fbo is None or self._pick_fbo.size() != QSize(w, h):
                fmt = QOpenGLFramebufferObjectFormat()
                fmt.setInternalTextureFormat(GL_RGBA32F)
                fmt.setAttachment(QOpenGLFramebufferObject.Attachment.Depth)
                self._pick_fbo = QOpenGLFramebufferObject(QSize(w, h), fmt)
                self._pick_dirty = True
            if self._pick_dirty or self._pick_image is None:
                self._pick_fbo.bind()
                self._draw_pick(w, h)
                self._pick_image = np.zeros((h, w, 4), dtype=np.float32)
                self._gl.glReadPixels(0, 0, w, h, GL_RGBA, GL_FLOAT, self._pick_image)
                self._pick_fbo.release()
                self._pick_dirty = False
        finally:
            self.doneCurrent()
        out = self._pick_image[py, px]
        return None if out[3] < 0.5 else out

    # ---- GL ------------------------------------------------------------------------

    def initializeGL(self) -> None:
        profile = QOpenGLVersionProfile()
        profile.setVersion(3, 3)
        profile.setProfile(QSurfaceFormat.OpenGLContextProfile.CoreProfile)
        gl = QOpenGLVersionFunctionsFactory.get(profile, self.context())
        if gl is None or not gl.initializeOpenGLFunctions():
            self.gl_failed.emit("OpenGL 3.3 core is not available on this display")
            return
        self._gl = gl
        self.context().aboutToBeDestroyed.connect(self.release_gl)
        self._face = self._program("face")
        self._picker = self._program("pick")
        self._background = self._program("background")
        self._vao = QOpenGLVertexArrayObject()
        self._vao.create()
        self._empty_vao = QOpenGLVertexArrayObject()
        self._empty_vao.create()
        self._vbo = QOpenGLBuffer(QOpenGLBuffer.Type.VertexBuffer)
        self._vbo.create()
        self._mesh_uploaded = False
        gl.glPixelStorei(GL_UNPACK_ALIGNMENT, 4)
        self.ready = True

    def _program(self, name: str) -> QOpenGLShaderProgram:
        program = QOpenGLShaderProgram(self)
        for kind, ext in ((QOpenGLShader.ShaderTypeBit.Vertex, "vert"), (QOpenGLShader.ShaderTypeBit.Fragment, "frag")):
            path = SHADERS / f"{name}.{ext}"
            if not program.addShaderFromSourceFile(kind, str(path)):
                raise RuntimeError(f"{path}: shader does not compile: {program.log()}")
        if not program.link():
            raise RuntimeError(f"{name} shaders do not link: {program.log()}")
        return program

    def _upload_pending(self) -> None:
        if self._mesh_data is not None and not self._mesh_uploaded:
            self._vao.bind()
            self._vbo.bind()
            self._vbo.allocate(self._mesh_data.tobytes(), self._mesh_data.nbytes)
            stride = VERTEX_FLOATS * 4
            for location, offset, size in ATTRIBUTES:
                self._face.enableAttributeArray(location)
                self._face.setAttributeBuffer(location, GL_FLOAT, offset * 4, size, stride)
            self._vao.release()
            self._mesh_uploaded = True
            self._pick_dirty = True
        for name, array in self._pending_maps.items():
            tex = self._textures.get(name)
            n = array.shape[0]
            if tex is None or tex.width() != n:
                if tex is not None:
                    tex.destroy()
                tex = _float_texture(n)
                self._textures[name] = tex
            _upload(tex, array, 0, 0)
        self._pending_maps = {}
        if self._pending_overlay is not None:
            image = self._pending_overlay
            self._textures["overlay"] = self._rgba_texture("overlay", image.width(), image.height())
            self._textures["overlay"].setData(QOpenGLTexture.PixelFormat.RGBA, QOpenGLTexture.PixelType.UInt8,
                                              bytes(image.constBits()))
            self._pending_overlay = None
        if self._pending_strokes is not None:
            image = self._pending_strokes
            tex = self._textures.get("strokes")
            if tex is None or tex.width() != image.shape[1]:
                tex = self._textures["strokes"] = self._rgba_texture("strokes", image.shape[1], image.shape[0])
            _upload_rgba(tex, image, 0, 0)
            self._pending_strokes = None

    def _rgba_texture(self, name: str, width: int, height: int) -> QOpenGLTexture:
        """A fresh RGBA8 texture (replacing any texture `name`)."""
        old = self._textures.pop(name, None)
        if old is not None:
            old.destroy()
        return _texture(width, height, QOpenGLTexture.TextureFormat.RGBA8_UNorm, QOpenGLTexture.PixelFormat.RGBA,
                        QOpenGLTexture.PixelType.UInt8)

    def _matrices(self, w: int, h: int) -> tuple[QMatrix4x4, QMatrix4x4]:
        view = self.camera.view()
        return self.camera.projection(w / max(h, 1)) * view, view

    def paintGL(self) -> None:
        if self._gl is None:
            return
        start = time.perf_counter()
        gl = self._gl
        self._upload_pending()
        ratio = self.devicePixelRatioF()
        w, h = int(self.width() * ratio), int(self.height() * ratio)
        gl.glViewport(0, 0, w, h)
        gl.glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT)
        gl.glDisable(GL_DEPTH_TEST)
        split_x = -1.0 if self.split is None else self.split * w
        self._background.bind()
        _uniforms(self._background, top=QVector3D(*BACKGROUND_TOP), bottom=QVector3D(*BACKGROUND_BOTTOM),
                  split_x=split_x)
        self._empty_vao.bind()
        gl.glDrawArrays(GL_TRIANGLES, 0, 3)
        self._empty_vao.release()
        self._background.release()
        texture = self._textures.get("result" if self.show_result or self.split is not None else "original")
        original = self._textures.get("original")
        if self._mesh_uploaded and texture is not None and original is not None:
            gl.glEnable(GL_DEPTH_TEST)
            mvp, model_view = self._matrices(w, h)
            program = self._face
            program.bind()
            overlay = self._textures.get("overlay")
            strokes = self._textures.get("strokes")
            _uniforms(program, mvp=mvp, model_view=model_view, light_dir=self.light_vector(),
                      albedo=QVector3D(*SKIN), ambient=0.22, show_overlay=bool(self.show_overlay and overlay),
                      show_strokes=bool(self.show_strokes and strokes), split_x=split_x,
                      normal_map=0, overlay=1, original_map=2, stroke_overlay=3)
            texture.bind(0)
            original.bind(2)
            for unit, tex in ((1, overlay), (3, strokes)):
                if tex is not None:
                    tex.bind(unit)
            self._vao.bind()
            gl.glDrawArrays(GL_TRIANGLES, 0, self._vertex_count)
            self._vao.release()
            program.release()
        self.frame_times.append(time.perf_counter() - start)

    def _draw_pick(self, w: int, h: int) -> None:
        gl = self._gl
        gl.glViewport(0, 0, w, h)
        gl.glClearColor(0.0, 0.0, 0.0, 0.0)
        gl.glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT)
        gl.glEnable(GL_DEPTH_TEST)
        self._picker.bind()
        _uniforms(self._picker, mvp=self._matrices(w, h)[0])
        self._vao.bind()
        gl.glDrawArrays(GL_TRIANGLES, 0, self._vertex_count)
        self._vao.release()
        self._picker.release()

    def resizeGL(self, w: int, h: int) -> None:
        self._pick_dirty = True

    def light_vector(self) -> QVector3D:
        """Direction towards the light in view space."""
        az, polar = math.radians(self.light_azimuth), math.radians(self.light_polar)
        return QVector3D(math.cos(az) * math.sin(polar), math.sin(az) * math.sin(polar), math.cos(polar))

    # ---- camera and light interaction ----------------------------------------------

    def _camera_moved(self) -> None:
        self._pick_dirty = True
        self.camera_changed.emit()
        self.update()

    def mousePressEvent(self, event: QMouseEvent) -> None:
        left = event.button() == Qt.MouseButton.LeftButton
        if left and self.split_hit(event.position().x()):
            self._drag = (event.button(), event.position(), "split")
            event.accept()
            return
        light = left and bool(event.modifiers() & (Qt.KeyboardModifier.ShiftModifier | Qt.KeyboardModifier.AltModifier))
        if event.button() in (Qt.MouseButton.RightButton, Qt.MouseButton.MiddleButton) or light:
            self._drag = (event.button(), event.position(), light)
            event.accept()
        else:
            event.ignore()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        if self._drag is None:
            event.ignore()
            return
        button, last, light = self._drag
        delta = event.position() - last
        self._drag = (button, event.position(), light)
        if light == "split":
            self.set_split(event.position().x() / max(self.width(), 1))
        elif light:
            self.set_light(self.light_azimuth - 0.5 * delta.x(), self.light_polar + 0.3 * delta.y())
        elif button == Qt.MouseButton.RightButton:
            self.camera.yaw += 0.4 * delta.x()
            self.camera.pitch = min(max(self.camera.pitch + 0.4 * delta.y(), -85.0), 85.0)
            self._camera_moved()
        else:
            scale = self.camera.distance * 0.0015
            right = self.camera.view().inverted()[0].mapVector(QVector3D(1.0, 0.0, 0.0))
            up = self.camera.view().inverted()[0].mapVector(QVector3D(0.0, 1.0, 0.0))
            self.camera.target -= right * (delta.x() * scale) - up * (delta.y() * scale)
            self._camera_moved()
        event.accept()

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        if self._drag is not None and event.button() == self._drag[0]:
            self._drag = None
            event.accept()
        else:
            event.ignore()

    def wheelEvent(self, event: QWheelEvent) -> None:
        steps = event.angleDelta().y() / 120.0
        home = self.camera.home[2]
        self.camera.distance = min(max(self.camera.distance * 0.9 ** steps, 0.25 * home), 4.0 * home)
        self._camera_moved()
        event.accept()


def _uniforms(program: QOpenGLShaderProgram, **values) -> None:
    """Set uniforms by name; ints and bools (samplers, flags) and floats need the explicit overloads."""
    for name, value in values.items():
        location = program.uniformLocation(name)
        if isinstance(value, (bool, int)):
            program.setUniformValue1i(location, int(value))
        elif isinstance(value, float):
            program.setUniformValue1f(location, value)
        else:
            program.setUniformValue(location, value)


def _texture(width: int, height: int, fmt, pixel_format, pixel_type) -> QOpenGLTexture:
    """A linear-filtered, edge-clamped 2D texture with storage allocated."""
    tex = QOpenGLTexture(QOpenGLTexture.Target.Target2D)
    tex.setSize(width, height)
    tex.setFormat(fmt)
    tex.setMinMagFilters(QOpenGLTexture.Filter.Linear, QOpenGLTexture.Filter.Linear)
    tex.setWrapMode(QOpenGLTexture.WrapMode.ClampToEdge)
    tex.allocateStorage(pixel_format, pixel_type)
    return tex


def _float_texture(n: int) -> QOpenGLTexture:
    """An n×n RGB float texture for normal maps."""
    return _texture(n, n, QOpenGLTexture.TextureFormat.RGB32F, QOpenGLTexture.PixelFormat.RGB,
                    QOpenGLTexture.PixelType.Float32)


def _upload(tex: QOpenGLTexture, block: np.ndarray, x: int, y: int) -> None:
    """Copy an `(h, w, 3)` float block into the texture at texel (x, y); map row r is texture row r."""
    data = np.ascontiguousarray(block, dtype=np.float32)
    h, w = data.shape[:2]
    tex.setData(x, y, 0, w, h, 1, QOpenGLTexture.PixelFormat.RGB, QOpenGLTexture.PixelType.Float32, data.tobytes())


def _upload_rgba(tex: QOpenGLTexture, block: np.ndarray, x: int, y: int) -> None:
    """Copy an `(h, w, 4)` uint8 block into an RGBA8 texture at texel (x, y)."""
    data = np.ascontiguousarray(block, dtype=np.uint8)
    h, w = data.shape[:2]
    tex.setData(x, y, 0, w, h, 1, QOpenGLTexture.PixelFormat.RGBA, QOpenGLTexture.PixelType.UInt8, data.tobytes())
