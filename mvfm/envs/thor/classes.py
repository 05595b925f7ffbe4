"""AI2-THOR object types, the two class vocabularies adapters offer, and the paper's targets in THOR types.

``"thor"`` vocabulary: ``("background", *THOR_OBJECT_TYPES)`` plus any further type met in the data (appended
in sorted order). ``"procroom"`` vocabulary: ProcRoom's ``CLASS_NAMES``, with THOR types mapped by
``THOR_TO_PROCROOM`` (types without a ProcRoom class count as background), so a policy or head trained in
ProcRoom runs on AI2-THOR data unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable

from mvfm.envs.procroom.catalog import CLASS_NAMES

THOR_OBJECT_TYPES: tuple[str, ...] = (
    "AlarmClock", "AluminumFoil", "Apple", "ArmChair", "BaseballBat", "BasketBall", "Bathtub", "BathtubBasin",
    "Bed", "Blinds", "Book", "Boots", "Bottle", "Bowl", "Box", "Bread", "ButterKnife", "CD", "Cabinet", "Candle",
    "CellPhone", "Chair", "Cloth", "CoffeeMachine", "CoffeeTable", "CounterTop", "CreditCard", "Cup", "Curtains",
    "Desk", "DeskLamp", "Desktop", "DiningTable", "DishSponge", "DogBed", "Drawer", "Dresser", "Dumbbell", "Egg",
    "Faucet", "Floor", "FloorLamp", "Footstool", "Fork", "Fridge", "GarbageBag", "GarbageCan", "HandTowel",
    "HandTowelHolder", "HousePlant", "Kettle", "KeyChain", "Knife", "Ladle", "Laptop", "LaundryHamper", "Lettuce",
    "LightSwitch", "Microwave", "Mirror", "Mug", "Newspaper", "Ottoman", "Painting", "Pan", "PaperTowelRoll",
    "Pen", "Pencil", "PepperShaker", "Pillow", "Plate", "Plunger", "Poster", "Pot", "Potato", "RemoteControl",
    "RoomDecor", "Safe", "SaltShaker", "ScrubBrush", "Shelf", "ShelvingUnit", "ShowerCurtain", "ShowerDoor",
    "ShowerGlass", "ShowerHead", "SideTable", "Sink", "SinkBasin", "SoapBar", "SoapBottle", "Sofa", "Spatula",
    "Spoon", "SprayBottle", "Statue", "Stool", "StoveBurner", "StoveKnob", "TVStand", "TableTopDecor",
    "TeddyBear", "Television", "TennisRacket", "TissueBox", "Toaster", "Toilet", "ToiletPaper",
    "ToiletPaperHanger", "Tomato", "Towel", "TowelHolder", "VacuumCleaner", "Vase", "Watch", "WateringCan",
    "Window", "WineBottle",
)
"""Object types of iTHOR (ai2thor 5); older releases used a few other names (SAVN's ``CoffeeMaker``, ``Lamp``)."""

PAPER_TARGETS_THOR: dict[str, tuple[str, ...]] = {
    "kitchen": ("Fridge", "Toaster", "Microwave", "Bottle", "CoffeeMachine", "Box", "GarbageCan", "Bowl"),
    "living_room": ("Laptop", "Pillow", "Television", "Box", "Vase", "KeyChain", "FloorLamp", "GarbageCan", "Bowl"),
    "bedroom": ("BasketBall", "TennisRacket", "Laptop", "CellPhone", "Mug", "HousePlant", "Book", "DeskLamp",
                "AlarmClock"),
    "bathroom": ("Sink", "SoapBottle", "ToiletPaper", "Towel", "Toilet"),
}
"""The paper's targets (IV-B) as AI2-THOR object types ("lamp" is FloorLamp in living rooms, DeskLamp in
bedrooms; "ball" is BasketBall)."""

THOR_TO_PROCROOM: dict[str, str] = {
    "Fridge": "fridge", "Toaster": "toaster", "Microwave": "microwave", "Bottle": "bottle", "WineBottle": "bottle",
    "CoffeeMachine": "coffee maker", "CoffeeMaker": "coffee maker", "Box": "box", "GarbageCan": "trash can",
    "Bowl": "bowl", "Laptop": "laptop", "Pillow": "pillow", "Television": "tv", "Vase": "vase",
    "KeyChain": "keychain", "FloorLamp": "lamp", "DeskLamp": "lamp", "Lamp": "lamp", "BasketBall": "ball",
    "TennisRacket": "racket", "CellPhone": "cellphone", "Mug": "mug", "HousePlant": "plant", "Book": "book",
    "AlarmClock": "alarm clock", "Sink": "sink", "SinkBasin": "sink", "SoapBottle": "soap bottle",
    "ToiletPaper": "toilet paper", "Towel": "towel", "HandTowel": "towel", "Toilet": "toilet",
    "Floor": "floor", "CounterTop": "counter", "DiningTable": "table", "CoffeeTable": "table", "Chair": "chair",
    "Stool": "chair", "Sofa": "sofa", "ArmChair": "sofa", "TVStand": "tv stand", "Shelf": "shelf",
    "ShelvingUnit": "shelf", "SideTable": "side table", "Bed": "bed", "Desk": "desk", "Dresser": "dresser",
    "Bathtub": "bathtub", "BathtubBasin": "bathtub", "TowelHolder": "towel rack", "HandTowelHolder": "towel rack",
    "Cabinet": "cabinet", "Drawer": "cabinet",
}
"""AI2-THOR types -> ProcRoom class names (the ``"procroom"`` vocabulary)."""

PROCROOM_TO_THOR: dict[str, str] = {
    "fridge": "Fridge", "toaster": "Toaster", "microwave": "Microwave", "bottle": "Bottle",
    "coffee maker": "CoffeeMachine", "box": "Box", "trash can": "GarbageCan", "bowl": "Bowl", "laptop": "Laptop",
    "pillow": "Pillow", "tv": "Television", "vase": "Vase", "keychain": "KeyChain", "lamp": "FloorLamp",
    "ball": "BasketBall", "racket": "TennisRacket", "cellphone": "CellPhone", "mug": "Mug", "plant": "HousePlant",
    "book": "Book", "alarm clock": "AlarmClock", "sink": "Sink", "soap bottle": "SoapBottle",
    "toilet paper": "ToiletPaper", "towel": "Towel", "toilet": "Toilet", "floor": "Floor", "counter": "CounterTop",
    "table": "DiningTable", "chair": "Chair", "sofa": "Sofa", "tv stand": "TVStand", "shelf": "Shelf",
    "side table": "SideTable", "bed": "Bed", "nightstand": "SideTable", "desk": "Desk", "dresser": "Dresser",
    "bathtub": "Bathtub", "towel rack": "TowelHolder", "cabinet": "Cabinet",
}
"""ProcRoom classes -> the AI2-THOR type written in exported object ids, so SAVN's tools see familiar types."""

VOCABULARIES = ("thor", "procroom")


def thor_class_names(extra_types: Iterable[str] = ()) -> tuple[str, ...]:
    """The ``"thor"`` vocabulary, extended by types met in the data that iTHOR's list lacks."""
    known = set(THOR_OBJECT_TYPES)
    extra = sorted({t for t in extra_types if t not in known})
    return ("background", *THOR_OBJECT_TYPES, *extra)


def class_names_for(vocabulary: str, object_types: Iterable[str] = ()) -> tuple[str, ...]:
    """Class names of a vocabulary (``"thor"`` or ``"procroom"``)."""
    if vocabulary == "thor":
        return thor_class_names(object_types)
    if vocabulary == "procroom":
        return tuple(CLASS_NAMES)
    raise ValueError(f"unknown class_vocabulary {vocabulary!r}; choose from {', '.join(VOCABULARIES)}")


def class_of_type(object_type: str, vocabulary: str, class_names: tuple[str, ...]) -> int:
    """Class id of an AI2-THOR object type in a vocabulary (0, background, when it has none)."""
    name = object_type if vocabulary == "thor" else THOR_TO_PROCROOM.get(object_type)
    if name is None:
        return 0
    try:
        return class_names.index(name)
    except ValueError:
        return 0
