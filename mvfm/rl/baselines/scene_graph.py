"""SP's object-relation graph: built from object co-occurrence in ProcRoom's train rooms, or read from a file.

Yang et al. 2019 build their scene prior from Visual Genome's object relationships. Visual Genome is not
available offline here, so the default graph is the co-occurrence of ProcRoom's object classes in the *train*
rooms only (never val or test, whose layouts the agent must not have seen): two classes are joined by an edge
(weight 1) when at least one train floor plan holds both (its fixed furniture and the movable objects it
places). A user's own graph replaces it with ``model.graph_path``: a JSON file

    {"classes": ["fridge", "microwave", ...], "adjacency": [[0, 1, ...], ...]}

with one row and column per class, symmetric, non-negative weights (the diagonal is ignored: the GCN adds self
loops). Its classes must be classes of the env (``env.class_names``) and of the det head (whose score of each
class is its node's detection input). Every SP run writes the graph it used to ``<run>/scene_graph.json`` in this
format (the default graph: a starting point for an edited one); checkpoints store it too, so evaluation needs no
file.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

GRAPH_FORMAT = "mvfm.scene_graph"


@dataclass(frozen=True)
class SceneGraph:
    """Node classes and a symmetric non-negative (n, n) adjacency (diagonal ignored)."""

    classes: tuple[str, ...]
    adjacency: np.ndarray
    source: str = ""
    """Where the graph comes from (the file, or how it was built)."""

    def to_json(self) -> dict:
        return {"format": GRAPH_FORMAT, "source": self.source, "classes": list(self.classes),
                "adjacency": np.asarray(self.adjacency, float).tolist()}

    @classmethod
    def from_json(cls, data: dict, where: str = "scene graph") -> SceneGraph:
        """Parse and check a graph (``where`` names it in the one-line error)."""
        if not isinstance(data, dict) or not isinstance(data.get("classes"), list) or "adjacency" not in data:
            raise ValueError(f"{where}: expected a JSON object with 'classes' (a list of class names) and "
                             "'adjacency' (one row per class)")
        classes = data["classes"]
        if not classes or not all(isinstance(c, str) for c in classes) or len(set(classes)) != len(classes):
            raise ValueError(f"{where}: 'classes' must be a non-empty list of distinct class names")
        try:
            adj = np.asarray(data["adjacency"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: 'adjacency' must be a {len(classes)} x {len(classes)} array of numbers") from None
        if adj.shape != (len(classes), len(classes)):
            raise ValueError(f"{where}: 'adjacency' is {'x'.join(map(str, adj.shape)) or 'a scalar'}, expected "
                             f"{len(classes)} x {len(classes)} (one row and column per class)")
        if not np.isfinite(adj).all() or (adj < 0).any() or not np.allclose(adj, adj.T):
            raise ValueError(f"{where}: 'adjacency' must be symmetric with finite non-negative weights")
        return cls(tuple(classes), adj, str(data.get("source") or where))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path

    def check_classes(self, known: Sequence[str], what: str) -> None:
        """Every node class must be one of ``known`` (the env's or the detector's classes)."""
        missing = [c for c in self.classes if c not in known]
        if missing:
            raise ValueError(f"{self.source}: class {missing[0]!r} is not a class of {what} "
                             f"({', '.join(c for c in known if c != 'background')})")


def load_graph(path: str | Path) -> SceneGraph:
    """A user's graph file (``model.graph_path``), checked (one-line errors)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"model.graph_path: {path} does not exist (a JSON scene graph, see "
                                "mvfm/rl/baselines/scene_graph.py)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"model.graph_path {path}: not JSON ({exc})") from None
    return SceneGraph.from_json(data, f"model.graph_path {path}")


def cooccurrence_graph(rooms: Iterable[set[str]], classes: Sequence[str], source: str = "") -> SceneGraph:
    """Edge (weight 1) between two classes that appear together in at least one of ``rooms`` (sets of classes)."""
    index = {c: i for i, c in enumerate(classes)}
    adj = np.zeros((len(classes), len(classes)))
    for objects in rooms:
        ids = sorted(index[c] for c in objects if c in index)
        adj[np.ix_(ids, ids)] = 1.0
    np.fill_diagonal(adj, 0.0)
    return SceneGraph(tuple(classes), adj, source)


def room_objects(room_id: str) -> set[str]:
    """The object classes of a ProcRoom floor plan: its fixed furniture and the movables it places."""
    from mvfm.envs.procroom.floorplan import floor_plan

    plan = floor_plan(room_id)
    return {o.category for o in plan.static} | {m.category for m in plan.movables}


def procroom_graph(objects: Callable[[str], set[str]] | None = None) -> SceneGraph:
    """The co-occurrence graph of ProcRoom's object classes over the train rooms of every room type."""
    from mvfm.envs.procroom.catalog import OBJECT_CLASSES, room_ids

    objects = objects or room_objects
    rooms = room_ids("train")
    return cooccurrence_graph((objects(r) for r in rooms), OBJECT_CLASSES,
                              f"co-occurrence in ProcRoom's {len(rooms)} train rooms")


def normalized_adjacency(adjacency: torch.Tensor) -> torch.Tensor:
    """Kipf & Welling's renormalised adjacency ``D^-1/2 (A + I) D^-1/2`` (D: the degrees of A + I).

    SAVN's gcn.py normalises its stored matrix the same way (``normalize_adj``) without adding I; the self loops
    here keep each node's own input in its update whatever the graph file holds on its diagonal.
    """
    a = adjacency.float().clone()
    a.fill_diagonal_(0.0)
    a = a + torch.eye(a.shape[0], dtype=a.dtype, device=a.device)
    d = a.sum(1).rsqrt()
    return d[:, None] * a * d[None, :]


def resolve_graph(graph_path: str | None, env_name: str, entry_point: str) -> SceneGraph:
    """``model.graph_path``'s graph, else the ProcRoom train-room graph (other envs must give a file)."""
    if graph_path:
        return load_graph(graph_path)
    if not entry_point.startswith("mvfm.envs.procroom"):
        raise ValueError(f"model.arch=sp on env {env_name!r} needs its object-relation graph: set model.graph_path "
                         "to a JSON scene graph over the env's classes (the default graph is built from ProcRoom's "
                         "train rooms)")
    return procroom_graph()
