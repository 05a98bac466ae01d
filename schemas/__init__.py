"""The canonical OpenEgo data model, defined once."""

from schemas.joints import JOINT_NAMES, NUM_JOINTS
from schemas.records import LicenseInfo, PlatformConfig, Primitive, QuarantineEntry, Recording, SourceRoot
from schemas.sources import ACTORS, SOURCE_IDS, Actor, Origin, Source, Split, recording_id
from schemas.tables import TABLES

__all__ = [
    "ACTORS", "JOINT_NAMES", "NUM_JOINTS", "SOURCE_IDS", "TABLES", "Actor", "LicenseInfo", "Origin",
    "PlatformConfig", "Primitive", "QuarantineEntry", "Recording", "Source", "SourceRoot", "Split",
    "recording_id",
]  # fmt: skip
