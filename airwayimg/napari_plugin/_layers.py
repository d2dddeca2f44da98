"""napari layer data from airwayimg files, as plain ``(data, kwargs, layer_type)`` tuples.

Nothing here imports napari: the tuples are what npe2 readers return, and tests check them
without a viewer. Coordinates follow napari's axis order (z, y, x):

- a stack is an Image layer in voxel indices with ``scale = (dz, dy, dx)`` um, so its world
  coordinates are um;
- everything of a process folder (surfaces, axis, contours, spindles) has its data in um
  already, as (z_um, y_um, x_um), with ``scale = (1, 1, 1)``.

Both therefore meet in the same world coordinates (um, the centre of the first voxel at the
origin), and a mesh never comes out rotated: the files' (x, y, z) columns are reversed once,
here, by :func:`xyz_to_zyx`.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import AirwayImgError

__all__ = [
    "LAYER_NAMES",
    "APICAL_RGBA",
    "BASAL_RGBA",
    "xyz_to_zyx",
    "stack_layers",
    "is_process_dir",
    "process_dir_layers",
    "surface_layers",
    "axis_layer",
    "contour_layer",
    "spindle_layers",
    "spindle_vectors",
    "poles_frame",
    "POLE_COLUMNS_UM",
]

#: Columns of the poles CSV the plugin writes (``airwayimg angles`` reads it, in um).
POLE_COLUMNS_UM = ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]

#: Layer names, so scripts and users can find each layer.
LAYER_NAMES = {
    "apical": "apical surface",
    "basal": "basal surface",
    "axis": "axis",
    "contours": "contours",
    "spindles": "spindles",
    "angles": "spindle angles",
}

UM = (1.0, 1.0, 1.0)  # layers whose data are already in um


def _rgba(name) -> tuple:
    import matplotlib.colors as mcolors

    return tuple(float(v) for v in mcolors.to_rgba(name))


def _qc_colours():
    from ..reconstruct.figures import APICAL_COLOUR, BASAL_COLOUR

    return _rgba(APICAL_COLOUR), _rgba(BASAL_COLOUR)


#: Apical orange and basal blue, the colours of the QC panels and the report.
APICAL_RGBA, BASAL_RGBA = _qc_colours()


def xyz_to_zyx(points_xyz) -> np.ndarray:
    """Reverse (x, y, z) columns into napari's (z, y, x) order.

    Examples
    --------
    >>> xyz_to_zyx([[1.0, 2.0, 3.0]]).tolist()
    [[3.0, 2.0, 1.0]]
    """
    return np.ascontiguousarray(np.asarray(points_xyz, dtype=float)[:, ::-1])


# ---------------------------------------------------------------------------- stacks
def stack_layers(path) -> list:
    """Image layer(s) of a stack any airwayimg reader reads, with the voxel size as ``scale``.

    Parameters
    ----------
    path : str or Path
        Anything :func:`airwayimg.io.open_stack` opens. Vendor files stay lazy (Dask).
        A multi-channel file gives one layer per channel (``name [ch N]``); a time
        series one (T, Z, Y, X) layer with ``scale = (1, dz, dy, dx)``.

    Returns
    -------
    list of (data, kwargs, 'image')

    Raises
    ------
    AirwayImgError
        The file cannot be read (the one-sentence message of the reader).
    """
    from ..io import open_stack

    first = open_stack(path, channel=0)
    n_channels = int(first.metadata.get("n_channels", 1) or 1)
    stacks = [first] + [open_stack(path, channel=c) for c in range(1, n_channels)]
    stem = Path(path).name.split(".")[0] or Path(path).name
    names = first.metadata.get("channel_names") or []
    out = []
    for c, s in enumerate(stacks):
        data = s.frames if s.n_frames > 1 else s.data
        scale = tuple(s.voxel_size_um)
        if s.n_frames > 1:
            scale = (1.0, *scale)
        label = names[c] if c < len(names) and names[c] else f"ch{c}"
        name = stem if n_channels == 1 else f"{stem} [{label}]"
        meta = {
            "airwayimg_source": str(path),
            "voxel_size_um": list(s.voxel_size_um),
            "voxel_size_source": s.voxel_size_source,
            "reader": s.reader,
            "channel": c,
            "frame_interval_min": s.frame_interval_min,
        }
        kwargs = {"name": name, "scale": scale, "metadata": meta, "blending": "additive"}
        if n_channels > 1:
            kwargs["colormap"] = ("green", "magenta", "cyan", "yellow")[c % 4]
        out.append((data, kwargs, "image"))
    return out


# ---------------------------------------------------------------------------- process folder
def is_process_dir(path) -> bool:
    """True for a folder holding ``geometry.json`` and ``axis.csv`` (an ``airwayimg process``
    output)."""
    p = Path(path)
    return p.is_dir() and (p / "geometry.json").is_file() and (p / "axis.csv").is_file()


def surface_layers(mesh_path, *, metadata=None) -> list:
    """Apical and basal Surface layers from a mesh with cell data ``surface`` (1, 2).

    Parameters
    ----------
    mesh_path : str or Path
        ``surfaces.vtu`` (or a .vtu/.vtk/.xdmf exported by ``process``): points (x, y, z)
        in um, triangle cells, cell data ``surface`` 1 apical / 2 basal.
    metadata : dict, optional
        Copied into each layer's metadata.

    Returns
    -------
    list of ((vertices_zyx_um, faces), kwargs, 'surface')
        Vertices are (z, y, x) in um with ``scale = (1, 1, 1)``; apical orange, basal
        blue (``vertex_colors``). A surface with no triangles is left out.

    Raises
    ------
    AirwayImgError
        The mesh cannot be read or has no ``surface`` cell data.
    """
    import meshio

    from ..reconstruct.surfaces import MESH_SURFACE_IDS

    try:
        mesh = meshio.read(mesh_path)
    except Exception as exc:  # meshio raises ReadError, KeyError, ValueError...
        raise AirwayImgError(f"{mesh_path}: is not a readable mesh ({exc})") from None
    if "surface" not in mesh.cell_data:
        raise AirwayImgError(
            f"{mesh_path}: has no 'surface' cell data (apical/basal ids); it is not a mesh "
            "written by airwayimg process"
        )
    points = np.asarray(mesh.points, dtype=float)
    out = []
    for kind, rgba, opacity in (("apical", APICAL_RGBA, 0.9), ("basal", BASAL_RGBA, 0.3)):
        sid = MESH_SURFACE_IDS[kind]
        faces = [
            np.asarray(block.data)[np.asarray(ids).astype(int) == sid]
            for block, ids in zip(mesh.cells, mesh.cell_data["surface"], strict=True)
            if block.type == "triangle"
        ]
        faces = np.concatenate(faces) if faces else np.zeros((0, 3), int)
        if len(faces) == 0:
            continue
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        vertices = xyz_to_zyx(points[used])
        local_faces = inverse.reshape(-1, 3).astype(np.int64)
        colours = np.tile(np.asarray(rgba, float), (len(vertices), 1))
        kwargs = {
            "name": LAYER_NAMES[kind],
            "scale": UM,
            "vertex_colors": colours,
            "opacity": opacity,
            "blending": "translucent",
            "metadata": {**(metadata or {}), "mesh": str(mesh_path), "surface": kind},
        }
        out.append(((vertices, local_faces), kwargs, "surface"))
    return out


def axis_layer(axis_frame: pd.DataFrame, *, metadata=None):
    """The central axis as a path Shapes layer, one path per branch (``branch_id``).

    Parameters
    ----------
    axis_frame : DataFrame
        ``axis.csv``: ``x_um, y_um, z_um`` (and ``branch_id`` when the tube branches);
        the stations of each branch in file order.
    metadata : dict, optional

    Returns
    -------
    (list of (K, 3) arrays, kwargs, 'shapes')
        Paths in (z, y, x) um; features: ``branch_id``, ``n_stations``, ``length_um``.
    """
    frame = axis_frame
    if "branch_id" in frame.columns:
        groups = [(int(b), g) for b, g in frame.groupby("branch_id", sort=True)]
    else:
        groups = [(0, frame)]
    paths, ids, counts, lengths = [], [], [], []
    for b, g in groups:
        pts = xyz_to_zyx(g[["x_um", "y_um", "z_um"]].to_numpy(float))
        if len(pts) < 2:
            continue
        paths.append(pts)
        ids.append(b)
        counts.append(len(pts))
        lengths.append(float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()))
    kwargs = {
        "name": LAYER_NAMES["axis"],
        "scale": UM,
        "shape_type": "path",
        "edge_color": "red",
        "edge_width": 2.0,
        "features": pd.DataFrame(
            {"branch_id": ids, "n_stations": counts, "length_um": lengths}
        ),
        "metadata": dict(metadata or {}),
    }
    return paths, kwargs, "shapes"


def contour_layer(contours: pd.DataFrame, *, voxel_size_um, metadata=None):
    """The per-slice contours as a Shapes layer of closed paths (apical orange, basal blue).

    Parameters
    ----------
    contours : DataFrame
        ``contours.csv`` (``z_index, z_um, loop_id, kind, point_index, x_um, y_um``).
    voxel_size_um : (3,) sequence of float
        ``(dz, dy, dx)`` of the process run.
    metadata : dict, optional

    Returns
    -------
    (list of (N + 1, 3) arrays, kwargs, 'shapes')
        Closed paths (last vertex = first) in (z, y, x) um, each in the plane of its
        slice; features ``z_index``, ``kind``.
    """
    from ..reconstruct.contours import loops_from_frame

    dz, dy, dx = (float(v) for v in voxel_size_um)
    loops_by_slice = loops_from_frame(contours, voxel_size_um=(dz, dy, dx))
    polys, zs, kinds, colours = [], [], [], []
    for z, loops in enumerate(loops_by_slice):
        for lp in loops:
            xy = lp.xy_um((dy, dx))
            xy = np.vstack([xy, xy[:1]])  # closed: a path back to its first vertex
            polys.append(np.column_stack([np.full(len(xy), z * dz), xy[:, 1], xy[:, 0]]))
            zs.append(z)
            kinds.append(lp.kind)
            colours.append(APICAL_RGBA if lp.kind == "apical" else BASAL_RGBA)
    kwargs = {
        "name": LAYER_NAMES["contours"],
        "scale": UM,
        # closed paths, not polygons: napari triangulates polygon faces, seconds per
        # thousand loops, and a contour has no face to show
        "shape_type": "path",
        "edge_color": np.asarray(colours, float).reshape(-1, 4),
        "edge_width": 0.5,
        "features": pd.DataFrame({"z_index": np.asarray(zs, int), "kind": kinds}),
        "metadata": dict(metadata or {}),
    }
    return polys, kwargs, "shapes"


def spindle_vectors(poles_um: np.ndarray) -> np.ndarray:
    """napari Vectors data (N, 2, 3) from poles ``x1, y1, z1, x2, y2, z2`` (um): each vector
    starts at pole 1 and ends at pole 2, in (z, y, x).

    Examples
    --------
    >>> spindle_vectors(np.array([[1.0, 2, 3, 4, 6, 8]])).tolist()
    [[[3.0, 2.0, 1.0], [5.0, 4.0, 3.0]]]
    """
    poles = np.asarray(poles_um, dtype=float).reshape(-1, 6)
    p1, p2 = xyz_to_zyx(poles[:, :3]), xyz_to_zyx(poles[:, 3:])
    return np.stack([p1, p2 - p1], axis=1)


def spindle_layers(angles: pd.DataFrame, poles_um=None, *, metadata=None) -> list:
    """Spindle midpoints as a Points layer and, when the poles are known, the spindles as a
    Vectors layer coloured by angle to the axis; the table's columns are the features.

    Parameters
    ----------
    angles : DataFrame
        ``angles.csv`` (``spindle_id, x_um, y_um, z_um, ..., angle_to_axis_deg, ...``).
    poles_um : (N, 6) array, optional
        ``x1, y1, z1, x2, y2, z2`` in um, row for row with ``angles``.
    metadata : dict, optional

    Returns
    -------
    list of layer-data tuples ('points', then 'vectors' when ``poles_um`` is given)
    """
    features = angles.reset_index(drop=True).copy()
    for c in features.columns:  # napari features want plain dtypes (no pandas NA)
        if str(features[c].dtype) == "boolean":
            features[c] = features[c].astype(object).where(features[c].notna(), None)
    mids = xyz_to_zyx(angles[["x_um", "y_um", "z_um"]].to_numpy(float))
    meta = dict(metadata or {})
    out = [
        (
            mids,
            {
                "name": LAYER_NAMES["spindles"],
                "scale": UM,
                "size": 3.0,
                "face_color": "angle_to_axis_deg",
                "face_colormap": "viridis",
                "face_contrast_limits": (0.0, 90.0),
                "features": features,
                "metadata": meta,
            },
            "points",
        )
    ]
    if poles_um is not None:
        out.append(
            (
                spindle_vectors(poles_um),
                {
                    "name": LAYER_NAMES["angles"],
                    "scale": UM,
                    "edge_width": 1.5,
                    "length": 1.0,
                    "edge_color": "angle_to_axis_deg",
                    "edge_colormap": "viridis",
                    "edge_contrast_limits": (0.0, 90.0),
                    "features": features,
                    "metadata": meta,
                },
                "vectors",
            )
        )
    return out


def _angle_poles(folder: Path, angles: pd.DataFrame, voxel_size_um):
    """Poles (N, 6) um for the rows of ``angles.csv``: from the spindle file named in
    ``angles_summary.json`` (read as ``airwayimg angles`` read it), else the folder's
    ``spindle_poles.csv``; None (with a warning) when neither matches."""
    from ..spindles import read_spindles

    cands = []
    summary = folder / "angles_summary.json"
    if summary.is_file():
        try:
            meta = json.loads(summary.read_text(encoding="utf-8"))
            cands.append((Path(meta["spindles_file"]), meta.get("format", "auto"),
                           meta.get("units", "um")))
        except (ValueError, KeyError, TypeError):
            pass
    cands.append((folder / "spindle_poles.csv", "auto", "um"))
    for path, fmt, units in cands:
        if not path.is_file():
            continue
        try:
            table = read_spindles(path, fmt=fmt, units=units, voxel_size_um=voxel_size_um)
        except AirwayImgError:
            continue
        if len(table) == len(angles):
            cols = ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]
            return table[cols].to_numpy(float)
    warnings.warn(
        f"{folder}: angles.csv has no matching spindle (poles) file, so the spindle "
        "directions (the 'spindle angles' vectors) are not shown",
        stacklevel=3,
    )
    return None


def process_dir_layers(path, *, with_image: bool = True) -> list:
    """Every layer of an ``airwayimg process`` folder, aligned with its input image.

    Parameters
    ----------
    path : str or Path
        The process folder (``geometry.json``, ``axis.csv``, ``contours.csv``,
        ``surfaces.vtu``; ``angles.csv`` when ``airwayimg angles`` has run there).
    with_image : bool
        Also open the input stack recorded in ``geometry.json`` (when it still
        exists), with the voxel size the run used.

    Returns
    -------
    list of layer-data tuples
        In order: the image, ``basal surface``, ``apical surface``, ``contours``, ``axis``,
        ``spindles`` and ``spindle angles`` (those present).

    Raises
    ------
    AirwayImgError
        Not a process folder, or a malformed file in it (named in the message).
    """
    from ..io import find_surfaces_mesh, read_process_dir  # the one reader of process folders

    folder = Path(path)
    _axis, geometry, contours = read_process_dir(folder)
    vox = [float(v) for v in geometry["voxel_size_um"]]
    meta = {"process_dir": str(folder), "voxel_size_um": vox}
    out = []
    src = geometry.get("input")
    if with_image and src and Path(src).exists():
        from ..io import open_stack

        ch = geometry.get("channel")
        try:
            s = open_stack(src, voxel_size_um=vox, channel=ch)
        except AirwayImgError as exc:
            warnings.warn(f"{folder}: the input {src} was not opened ({exc})", stacklevel=2)
        else:
            out.append(
                (s.data, {"name": Path(src).name.split(".")[0], "scale": tuple(vox),
                          "metadata": {**meta, "airwayimg_source": src}}, "image")
            )
    mesh = find_surfaces_mesh(folder, geometry)
    if mesh is not None and mesh.suffix.lower() not in (".vtu", ".vtk", ".xdmf"):
        mesh = None  # an .stl/.ply/.obj/.off export has no apical/basal ids
    if mesh is not None:
        out.extend(reversed(surface_layers(mesh, metadata=meta)))  # basal first, apical on top
    else:
        warnings.warn(
            f"{folder}: no surfaces.vtu (and no .vtu/.vtk/.xdmf --export mesh); the surfaces "
            "are not shown: rerun 'airwayimg process'",
            stacklevel=2,
        )
    if contours is not None and len(contours):
        out.append(contour_layer(contours, voxel_size_um=vox, metadata=meta))
    out.append(axis_layer(pd.read_csv(folder / "axis.csv"), metadata=meta))
    angles_path = folder / "angles.csv"
    if angles_path.is_file():
        try:
            angles = pd.read_csv(angles_path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise AirwayImgError(f"{angles_path}: is not a readable CSV file ({exc})") from None
        need = ["x_um", "y_um", "z_um", "angle_to_axis_deg"]
        missing = [c for c in need if c not in angles.columns]
        if missing:
            raise AirwayImgError(f"{angles_path}: lacks column(s) {', '.join(missing)}")
        if len(angles):
            poles = _angle_poles(folder, angles, vox)
            out.extend(spindle_layers(angles, poles, metadata=meta))
    return out


def poles_frame(points_zyx_um) -> pd.DataFrame:
    """Pair consecutive clicked points into spindles: the poles table in um.

    Parameters
    ----------
    points_zyx_um : (N, 3) or (N, D > 3) array of float
        World coordinates (um) in napari's order; with more than three columns the last
        three are z, y, x. Points 1 and 2 are the poles of spindle 1, points 3 and 4 of
        spindle 2, ...; an odd last point (a spindle still waiting for its second pole)
        is left out.

    Returns
    -------
    DataFrame
        ``spindle_id`` (1-based) and :data:`POLE_COLUMNS_UM`.

    Examples
    --------
    >>> poles_frame([[0, 1, 2], [3, 4, 5], [9, 9, 9]]).to_numpy().tolist()
    [[1.0, 2.0, 1.0, 0.0, 5.0, 4.0, 3.0]]
    """
    pts = np.asarray(points_zyx_um, dtype=float)
    pts = pts.reshape(-1, pts.shape[-1] if pts.ndim == 2 else 3)[:, -3:]
    n = len(pts) // 2
    first, second = pts[0 : 2 * n : 2], pts[1 : 2 * n : 2]
    xyz = np.column_stack([first[:, ::-1], second[:, ::-1]]) if n else np.zeros((0, 6))
    out = pd.DataFrame({"spindle_id": np.arange(1, n + 1)})
    for j, c in enumerate(POLE_COLUMNS_UM):
        out[c] = xyz[:, j]
    return out
