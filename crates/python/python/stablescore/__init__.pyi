"""Type stubs of stablescore (the extension module stablescore._stablescore)."""

import os
from typing import Any, Optional, Protocol, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

class _HasMesh(Protocol):
    vertices: Any
    faces: Any

PathLike = Union[str, os.PathLike[str]]
MeshLike = Union[PathLike, "Mesh", Tuple[npt.ArrayLike, npt.ArrayLike], _HasMesh]
SurfacePoints = Tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]
LandmarksLike = Union[PathLike, Tuple[PathLike, PathLike], npt.ArrayLike]

class Mesh:
    """A triangle mesh; ``Mesh(vertices, faces)`` checks the arrays as a loaded file is."""

    def __init__(self, vertices: npt.ArrayLike, faces: npt.ArrayLike) -> None: ...
    @property
    def vertices(self) -> npt.NDArray[np.float64]: ...
    @property
    def faces(self) -> npt.NDArray[np.int64]: ...
    @property
    def uv(self) -> Optional[npt.NDArray[np.float64]]: ...
    @property
    def uv_faces(self) -> Optional[npt.NDArray[np.int64]]: ...
    @property
    def texture(self) -> Optional[npt.NDArray[np.uint8]]: ...
    @property
    def colors(self) -> Optional[npt.NDArray[np.float64]]: ...
    @property
    def name(self) -> str: ...
    @property
    def area(self) -> float: ...
    def save(self, path: PathLike) -> None: ...
    def __len__(self) -> int: ...

class Plan:
    """The registration's plan; ``Plan()`` is the shipped one."""

    def __init__(self) -> None: ...
    @staticmethod
    def load(path: PathLike) -> "Plan": ...
    @staticmethod
    def from_toml(text: str) -> "Plan": ...
    def to_toml(self) -> str: ...
    @property
    def summary(self) -> str: ...
    @property
    def needs_model(self) -> bool: ...

class Registration:
    """A finished registration of a source onto a target."""

    @property
    def registered_vertices(self) -> npt.NDArray[np.float64]: ...
    @property
    def registered(self) -> Mesh: ...
    @property
    def correspondence(self) -> SurfacePoints: ...
    @property
    def target_to_source(self) -> SurfacePoints: ...
    def point_map(self) -> Tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]: ...
    @property
    def report(self) -> dict[str, Any]: ...
    @property
    def iterations(self) -> int: ...
    @property
    def seconds(self) -> float: ...
    def save(self, dir: PathLike) -> None: ...

def load_mesh(path: PathLike, *, allow_external_refs: bool = False) -> Mesh: ...
def register(
    source: MeshLike,
    target: MeshLike,
    *,
    plan: Union[None, Plan, PathLike] = None,
    iters: Optional[int] = None,
    landmarks: Optional[LandmarksLike] = None,
    backend: str = "flex",
    progress: bool = True,
    model: Optional[PathLike] = None,
    guidance: Optional[str] = None,
    orientation: Optional[str] = None,
    up: Optional[str] = None,
    views: Optional[str] = None,
    allow_external_refs: bool = False,
) -> Registration: ...
def geodesic_error(
    target: MeshLike,
    pred: Union[Registration, SurfacePoints, npt.ArrayLike],
    gt: Union[npt.ArrayLike, PathLike],
) -> dict[str, float]: ...
def transfer_texture(
    source: PathLike,
    target: PathLike,
    correspondence: PathLike,
    out: PathLike,
    *,
    direction: str = "to_source",
    size: int = 1024,
    vertex_colors: bool = False,
    allow_external_refs: bool = False,
) -> dict[str, Any]: ...
def transfer_rig(
    source: PathLike,
    registered: PathLike,
    out: PathLike,
    *,
    target: Optional[PathLike] = None,
    target_to_source: Optional[PathLike] = None,
    allow_external_refs: bool = False,
) -> dict[str, Any]: ...
def retopo(
    registered: PathLike,
    source: PathLike,
    target: PathLike,
    out: PathLike,
    *,
    allow_external_refs: bool = False,
) -> dict[str, Any]: ...
