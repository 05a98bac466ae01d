"""License facts of the six sources (from the OpenEgo attribution list and each dataset's terms)."""

from __future__ import annotations

from schemas.records import LicenseInfo

LICENSES: dict[str, LicenseInfo] = {
    "captaincook4d": LicenseInfo(
        source="captaincook4d",
        license_id="Apache-2.0",
        license_url="https://www.apache.org/licenses/LICENSE-2.0",
        attribution="Peddi et al., CaptainCook4D: A Dataset for Understanding Errors in Procedural Activities, NeurIPS 2024 D&B",
        commercial_use=True,
        derivatives_allowed=True,
        redistribution="allowed",
        notes="Annotations repository MIT; dataset Apache-2.0.",
    ),
    "hoi4d": LicenseInfo(
        source="hoi4d",
        license_id="CC-BY-NC-4.0",
        license_url="https://creativecommons.org/licenses/by-nc/4.0/",
        attribution="Liu et al., HOI4D: A 4D Egocentric Dataset for Category-Level Human-Object Interaction, CVPR 2022",
        commercial_use=False,
        derivatives_allowed=True,
        redistribution="allowed",
        notes="Non-commercial use only.",
    ),
    "holoassist": LicenseInfo(
        source="holoassist",
        license_id="CDLA-Permissive-2.0",
        license_url="https://cdla.dev/permissive-2-0/",
        attribution="Wang et al., HoloAssist: an Egocentric Human Interaction Dataset for Interactive AI Assistants in the Real World, ICCV 2023",
        commercial_use=True,
        derivatives_allowed=True,
        redistribution="allowed",
        notes="",
    ),
    "egodex": LicenseInfo(
        source="egodex",
        license_id="CC-BY-NC-ND-4.0",
        license_url="https://creativecommons.org/licenses/by-nc-nd/4.0/",
        attribution="Hoque et al., EgoDex: Learning Dexterous Manipulation from Large-Scale Egocentric Video, Apple 2025",
        commercial_use=False,
        derivatives_allowed=False,
        redistribution="permission_required",
        notes="No derivatives: converted joints may not be redistributed without permission; non-commercial.",
    ),
    "hot3d": LicenseInfo(
        source="hot3d",
        license_id="CC-BY-SA-4.0/CC-BY-NC-SA-4.0",
        license_url="https://www.projectaria.com/datasets/hot3d/license/",
        attribution="Banerjee et al., HOT3D: Hand and Object Tracking in 3D from Egocentric Multi-View Videos, CVPR 2025",
        commercial_use=False,
        derivatives_allowed=True,
        redistribution="permission_required",
        notes="CC BY-SA 4.0 or CC BY-NC-SA 4.0 depending on subset, under the HOT3D license agreement; treated as non-commercial unless the subset says otherwise.",
    ),
    "hocap": LicenseInfo(
        source="hocap",
        license_id="CC-BY-4.0",
        license_url="https://creativecommons.org/licenses/by/4.0/",
        attribution="Wang et al., HO-Cap: A Capture System and Dataset for 3D Reconstruction and Pose Tracking of Hand-Object Interaction",
        commercial_use=True,
        derivatives_allowed=True,
        redistribution="allowed",
        notes="",
    ),
}


def license_id(source: str) -> str:
    return LICENSES[source].license_id
