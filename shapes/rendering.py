"""Headless depth + normal + mask rendering with pyrender on EGL.

``PYOPENGL_PLATFORM`` must be chosen before PyOpenGL is first imported; this module sets it to
``egl`` unless the user has set it already (``osmesa`` also works where OSMesa is installed). Import
this module before anything that imports pyrender or PyOpenGL.

One render pass gives the z-depth (pyrender's depth buffer) and, through a face-id shader
(``shaders/segmentation.*``), the index of the triangle seen at every pixel, from which the normal
is the exact face normal of the rendered mesh. pyrender draws this pass without multisampling, so
depth, mask and normals are free of anti-aliasing blends at silhouettes.

Frames: cameras are given in the OpenCV convention (``T_world_cam``, x right, y down, z forward) and
converted to OpenGL (y up, z back) only here. Normals are returned in the OpenCV camera frame, unit
length, oriented towards the camera (meshes with inverted or inconsistent winding, as in ShapeNet,
give the same result).

Processes: a GL context cannot cross ``fork``. :class:`DepthNormalRenderer` creates its context
lazily on the first :meth:`~DepthNormalRenderer.render` and drops it when pickled, so a dataset
holding one can be sent to ``spawn``/``forkserver`` DataLoader workers, each of which makes its own
context. Workers *forked* from a process that already used EGL hang: use
``multiprocessing_context="spawn"``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import trimesh  # noqa: E402

SHADER_DIR = Path(__file__).with_name("shaders")
_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
_MAX_CACHED_MESHES = 8
_MAX_FACE_IDS = 1 << 24  # triangle ids are written to 24 bits of RGB


@dataclass(frozen=True)
class RenderedView:
    """One rendered view.

    Attributes:
        depth: (H, W) float32 z-depth along the camera's +z axis; 0 where nothing is hit.
        mask: (H, W) bool, true where the object is hit.
        normals: (H, W, 3) float32 unit normals in the OpenCV camera frame, facing the camera; 0 off
            the mask.
    """

    depth: np.ndarray
    mask: np.ndarray
    normals: np.ndarray


class _FaceIdProgramCache(pyrender.shader_program.ShaderProgramCache):
    """pyrender's program cache reading our shaders: its SEG pass then writes triangle ids."""

    def __init__(self):
        super().__init__(shader_dir=str(SHADER_DIR))


_CONTEXT: pyrender.OffscreenRenderer | None = None
_CONTEXT_PID: int | None = None


def _process_context() -> pyrender.OffscreenRenderer:
    """The process's offscreen GL context, made on first use.

    One per process, because pyrender's EGL teardown terminates the display that all contexts of a
    process share (deleting one renderer would break the others).
    """
    global _CONTEXT, _CONTEXT_PID
    if _CONTEXT is not None and _CONTEXT_PID != os.getpid():
        raise RuntimeError(
            "this process was forked from one that had already used EGL: its GL context cannot be "
            "used here. Start DataLoader workers with multiprocessing_context='spawn' (or "
            "'forkserver')."
        )
    if _CONTEXT is None:
        try:
            _CONTEXT = pyrender.OffscreenRenderer(64, 64)
        except Exception as error:  # PyOpenGL raises several unrelated types here
            platform = os.environ.get("PYOPENGL_PLATFORM")
            raise RuntimeError(
                f"cannot create an offscreen OpenGL context (PYOPENGL_PLATFORM={platform!r}): "
                f"{error}. Headless rendering needs EGL with Mesa: on Debian/Ubuntu `apt-get "
                "install libegl1 libegl-mesa0 libgl1-mesa-dri`."
            ) from error
        _CONTEXT._renderer._program_cache = _FaceIdProgramCache()
        _CONTEXT_PID = os.getpid()
    return _CONTEXT


class DepthNormalRenderer:
    """Renders depth, mask and camera-frame normals of a triangle mesh from pinhole cameras.

    Args:
        height, width: image size in pixels.
        znear, zfar: clipping distances (scene units). Depth precision is about
            ``z² / znear · 2⁻²⁴`` (24-bit depth buffer), ~5e-6 relative at z = 2 with the default.

    All renderers of a process share one GL context, created on the first :meth:`render` (so
    construct renderers anywhere, including before forking); pickling keeps only the settings.
    """

    def __init__(self, height: int, width: int, znear: float = 0.05, zfar: float = 100.0):
        if height <= 0 or width <= 0:
            raise ValueError(f"image size must be positive, got height={height}, width={width}")
        if not 0.0 < znear < zfar:
            raise ValueError(f"need 0 < znear < zfar, got znear={znear}, zfar={zfar}")
        self.height, self.width, self.znear, self.zfar = height, width, znear, zfar
        self._scene = None
        self._mesh_node = None
        self._meshes: dict[int, tuple[trimesh.Trimesh, pyrender.Mesh]] = {}

    def __getstate__(self):
        return {"height": self.height, "width": self.width, "znear": self.znear, "zfar": self.zfar}

    def __setstate__(self, state):
        self.__init__(**state)

    def _context(self) -> pyrender.OffscreenRenderer:
        context = _process_context()
        context.viewport_width, context.viewport_height = self.width, self.height
        if self._scene is None:
            self._scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        return context

    def close(self) -> None:
        """Forget this renderer's scene and meshes (the process's GL context stays for other
        renderers)."""
        self._scene, self._mesh_node = None, None
        self._meshes.clear()

    def _pyrender_mesh(self, mesh: trimesh.Trimesh) -> pyrender.Mesh:
        cached = self._meshes.get(id(mesh))
        if cached is None or cached[0] is not mesh:
            if len(self._meshes) >= _MAX_CACHED_MESHES:
                self._meshes.pop(next(iter(self._meshes)))
            if 2 * len(mesh.faces) >= _MAX_FACE_IDS:
                raise ValueError(
                    f"mesh has {len(mesh.faces)} faces; at most {_MAX_FACE_IDS // 2 - 1} can be "
                    "rendered"
                )
            # pyrender's SEG pass always culls back faces: draw every triangle with both windings,
            # so triangle i and i + F are the two sides of face i.
            two_sided = trimesh.Trimesh(
                mesh.vertices, np.concatenate([mesh.faces, mesh.faces[:, ::-1]]), process=False
            )
            cached = (mesh, pyrender.Mesh.from_trimesh(two_sided, smooth=False))
            self._meshes[id(mesh)] = cached
        return cached[1]

    def render(
        self,
        mesh: trimesh.Trimesh,
        intrinsics: np.ndarray,
        cam_to_world: np.ndarray,
        obj_to_world: np.ndarray | None = None,
    ) -> RenderedView:
        """Render ``mesh`` placed by ``obj_to_world`` from the camera ``cam_to_world``.

        Args:
            mesh: triangle mesh in its object frame (need not be watertight or consistently wound).
            intrinsics: (3, 3) ``K``, pixel centres at integer coordinates.
            cam_to_world: (4, 4) rigid ``T_world_cam``, OpenCV axes.
            obj_to_world: (4, 4) ``T_world_obj`` = ``[[R·diag(s), p], [0, 1]]`` (anisotropic scale
                allowed, no shear); identity by default.

        Returns:
            The :class:`RenderedView`.
        """
        intrinsics = np.asarray(intrinsics, dtype=np.float64)
        cam_to_world = np.asarray(cam_to_world, dtype=np.float64)
        obj_to_world = (
            np.eye(4) if obj_to_world is None else np.asarray(obj_to_world, dtype=np.float64)
        )
        _check_inputs(mesh, intrinsics, cam_to_world, obj_to_world)
        renderer = self._context()
        scene = self._scene
        pyrender_mesh = self._pyrender_mesh(mesh)
        if self._mesh_node is None or self._mesh_node.mesh is not pyrender_mesh:
            if self._mesh_node is not None:
                scene.remove_node(self._mesh_node)
            self._mesh_node = scene.add(pyrender_mesh)
        scene.set_pose(self._mesh_node, obj_to_world)
        camera = pyrender.IntrinsicsCamera(
            fx=intrinsics[0, 0],
            fy=intrinsics[1, 1],
            cx=intrinsics[0, 2] + 0.5,  # OpenGL pixel centres are at half-integers
            cy=intrinsics[1, 2] + 0.5,
            znear=self.znear,
            zfar=self.zfar,
        )
        camera_node = scene.add(camera, pose=cam_to_world @ _OPENCV_TO_OPENGL)
        try:
            face_ids, depth = renderer.render(
                scene, flags=pyrender.RenderFlags.SEG, seg_node_map={self._mesh_node: 0}
            )
        finally:
            scene.remove_node(camera_node)
        rgba = np.zeros((*face_ids.shape[:2], 4), dtype=np.uint8)
        rgba[..., :3] = face_ids
        triangle = rgba.view("<u4")[..., 0]  # R + 256 G + 65536 B
        mask = (triangle > 0) & (depth > 0)
        normals = _triangle_normal_table(mesh, cam_to_world, obj_to_world)[
            np.where(mask, triangle, 0)
        ]
        return RenderedView(
            depth=np.where(mask, depth, 0.0).astype(np.float32), mask=mask, normals=normals
        )


def _check_inputs(mesh, intrinsics, cam_to_world, obj_to_world) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh must be a non-empty trimesh.Trimesh, got {type(mesh).__name__}")
    for name, value, shape in (
        ("intrinsics", intrinsics, (3, 3)),
        ("cam_to_world", cam_to_world, (4, 4)),
        ("obj_to_world", obj_to_world, (4, 4)),
    ):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{name} contains NaN or inf")
    rotation = cam_to_world[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-5):
        raise ValueError("cam_to_world must be rigid (orthonormal rotation)")
    linear = obj_to_world[:3, :3]
    columns = linear / np.linalg.norm(linear, axis=0)
    if not np.allclose(columns.T @ columns, np.eye(3), atol=1e-5):
        raise ValueError("obj_to_world must be R·diag(s) with positive s (no shear)")


def _triangle_normal_table(mesh, cam_to_world, obj_to_world) -> np.ndarray:
    """(2F + 1, 3) float32 camera-frame normal per drawn triangle id (0 = background, then both
    sides).

    A face is planar, so which side of it the camera sees is the same at every pixel: each face's
    normal is oriented towards the camera once, here, instead of per pixel. A zero-area face
    (collinear or coincident corners, as real CAD models have; trimesh gives it the normal 0) keeps
    0: it covers no pixel.
    """
    # normals transform with the inverse transpose of the linear part: object -> world -> camera
    normal_matrix = cam_to_world[:3, :3].T @ np.linalg.inv(obj_to_world[:3, :3]).T
    normals = np.asarray(mesh.face_normals) @ normal_matrix.T
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    world_to_cam = np.linalg.inv(cam_to_world) @ obj_to_world
    corner = (
        np.asarray(mesh.vertices)[mesh.faces[:, 0]] @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    )
    # face the camera at 0
    normals *= np.where((normals * corner).sum(-1, keepdims=True) > 0, -1.0, 1.0)
    return np.concatenate([np.zeros((1, 3)), normals, normals]).astype(np.float32)
