"""What ProcRoom rooms are made of: room types, floor-plan ids and splits, object categories and targets."""

from __future__ import annotations

ROOM_TYPES: tuple[str, ...] = ("kitchen", "living_room", "bedroom", "bathroom")
PLANS_PER_TYPE = 30
SPLITS: dict[str, range] = {"train": range(1, 23), "val": range(23, 27), "test": range(27, 31)}
"""22 train / 4 val / 4 test floor plans per room type (paper IV-B), numbered 1..30."""

TARGETS: dict[str, tuple[str, ...]] = {
    "kitchen": ("fridge", "toaster", "microwave", "bottle", "coffee maker", "box", "trash can", "bowl"),
    "living_room": ("laptop", "pillow", "tv", "box", "vase", "keychain", "lamp", "trash can", "bowl"),
    "bedroom": ("ball", "racket", "laptop", "cellphone", "mug", "plant", "book", "lamp", "alarm clock"),
    "bathroom": ("sink", "soap bottle", "toilet paper", "towel", "toilet"),
}
"""The paper's navigation targets per room type (IV-B), exactly."""

STRUCTURE: tuple[str, ...] = ("floor", "wall", "ceiling")
FURNITURE: tuple[str, ...] = (
    "counter", "table", "chair", "sofa", "tv stand", "shelf", "side table", "bed", "nightstand", "desk",
    "dresser", "bathtub", "towel rack", "cabinet",
)
TARGET_CLASSES: tuple[str, ...] = tuple(sorted({t for ts in TARGETS.values() for t in ts}))

CLASS_NAMES: tuple[str, ...] = ("background", *STRUCTURE, *FURNITURE, *TARGET_CLASSES)
"""Every semantic class; the index is the class id in ``semantic`` masks and the ``target`` observation."""
CLASS_ID: dict[str, int] = {n: i for i, n in enumerate(CLASS_NAMES)}
OBJECT_CLASSES: tuple[str, ...] = (*FURNITURE, *TARGET_CLASSES)
"""Object categories (C in the paper's C+1 segmentation maps): everything but background and structure."""


def room_id(room_type: str, index: int) -> str:
    """``room_id("kitchen", 7) == "kitchen_07"``."""
    if room_type not in ROOM_TYPES:
        raise ValueError(f"unknown room type {room_type!r}; choose from {', '.join(ROOM_TYPES)}")
    if not 1 <= index <= PLANS_PER_TYPE:
        raise ValueError(f"floor plan index must be 1..{PLANS_PER_TYPE}, got {index}")
    return f"{room_type}_{index:02d}"


def parse_room_id(rid: str) -> tuple[str, int]:
    """Split ``"living_room_12"`` into ``("living_room", 12)``; malformed ids raise ValueError."""
    base, _, num = rid.rpartition("_")
    if base not in ROOM_TYPES or not num.isdigit() or not 1 <= int(num) <= PLANS_PER_TYPE:
        raise ValueError(
            f"unknown room {rid!r}: room ids are <type>_<NN> with type in {', '.join(ROOM_TYPES)} and NN in "
            f"01..{PLANS_PER_TYPE} (e.g. kitchen_07); `mvfm sim rooms` lists them"
        )
    return base, int(num)


def split_of(rid: str) -> str:
    _, index = parse_room_id(rid)
    return next(s for s, r in SPLITS.items() if index in r)


def room_ids(split: str = "all", room_types: tuple[str, ...] | list[str] = ROOM_TYPES) -> list[str]:
    """Room ids of a split (``train``, ``val``, ``test`` or ``all``), for the given room types."""
    if split != "all" and split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from train, val, test, all")
    for t in room_types:
        if t not in ROOM_TYPES:
            raise ValueError(f"unknown room type {t!r}; choose from {', '.join(ROOM_TYPES)}")
    indices = range(1, PLANS_PER_TYPE + 1) if split == "all" else SPLITS[split]
    return [room_id(t, i) for t in room_types for i in indices]


def class_id(name: str) -> int:
    if name not in CLASS_ID:
        raise ValueError(f"unknown class {name!r}; targets are: {', '.join(TARGET_CLASSES)}")
    return CLASS_ID[name]
