"""Tasks, objects and primitive templates the sample writers draw from."""

from __future__ import annotations

# Object name -> (BGR colour, shape) as drawn in sample videos: the image tells where it is.
OBJECTS: dict[str, tuple[tuple[int, int, int], str]] = {
    "mug": ((40, 40, 200), "circle"),
    "kettle": ((60, 60, 60), "box"),
    "coffee jar": ((30, 80, 120), "box"),
    "spoon": ((200, 200, 200), "bar"),
    "bread": ((80, 170, 220), "box"),
    "knife": ((170, 170, 170), "bar"),
    "plate": ((235, 235, 235), "circle"),
    "cheese": ((60, 210, 240), "box"),
    "cup": ((200, 90, 40), "circle"),
    "book": ((40, 140, 40), "box"),
    "pen": ((150, 40, 150), "bar"),
    "phone": ((20, 20, 20), "box"),
    "bottle": ((180, 120, 30), "circle"),
    "glass": ((220, 200, 160), "circle"),
    "bowl": ((90, 90, 200), "circle"),
    "cutting board": ((60, 110, 160), "box"),
    "tomato": ((30, 30, 230), "circle"),
    "remote control": ((230, 230, 230), "bar"),
    "box": ((50, 120, 200), "box"),
    "screwdriver": ((0, 160, 230), "bar"),
}

# Task -> the objects on the table while it is performed.
TASKS: dict[str, tuple[str, ...]] = {
    "make coffee": ("mug", "kettle", "coffee jar", "spoon"),
    "assemble a sandwich": ("bread", "knife", "plate", "cheese"),
    "tidy the desk": ("cup", "book", "pen", "phone"),
    "pour water": ("bottle", "glass", "bowl"),
    "slice a tomato": ("tomato", "knife", "cutting board", "plate"),
    "pack a box": ("box", "remote control", "phone", "book"),
    "fix a shelf": ("screwdriver", "box", "cup"),
}

# Verb -> (label template, what the acting hand does). {hand} is "left hand"/"right hand"/"both hands".
VERBS: dict[str, str] = {
    "pick_up": "{hand} picks up the {obj}",
    "place": "{hand} places the {obj} on the table",
    "push": "{hand} pushes the {obj} to the side",
    "lift": "{hand} lift the {obj}",
    "grasp": "{hand} grasps the {obj}",
    "look": "person looks at the {obj}",
}
