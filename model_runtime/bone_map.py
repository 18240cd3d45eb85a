# SPDX-License-Identifier: GPL-3.0-or-later
"""Which of a rig's bones play the 9 generated bones (bpy-free).

Slots, in TED bone order (parent joint -> child joint):

    spine        0 -> 1  the chest-level spine bone: mid/upper spine to the neck base
    neck         1 -> 2  the (lowest) neck bone
    head         2 -> 3  the head bone
    clavicle.L   1 -> 4  neck base to the left shoulder
    upper_arm.L  4 -> 5
    forearm.L    5 -> 6
    clavicle.R, upper_arm.R, forearm.R: the same on the right (joints 7-9)

`.L` is the character's own left (TED joints 4-6), as in Blender's, Mixamo's, VRM's and every
other family's "left".

Detection works on normalised names: namespaces before ':' (mixamorig:, mixamorig1:), known
prefixes (CC_Base_, Bip01, J_Bip_, m_avg_), DEF-/ORG-/MCH- (kept as the bone's kind), separators
and camelCase split into words, a side word (L/R/Left/Right, leading or trailing) and a trailing
index (spine.003, Spine2, neck_01) taken apart. What is left (the "core") is matched against
ordered aliases per slot.

Rigify: a generated rig holds the metarig's bones three times over (ORG- originals, DEF-
deforming copies driven by constraints, and the controls the animator keys). Keys must go on
bones that are animated, so the detector picks the FK controls when they exist (upper_arm_fk.L,
spine_fk.003, neck, head, shoulder.L), else the DEF- bones (a game export with only DEF- bones),
else ORG-, else the metarig's own names. MCH- bones and IK/tweak controls are never picked.
Note: Rigify's arm IK_FK switch defaults to IK; the FK controls only move the arm when it is 1.

With `parents`, "spine" is the parent of the neck bone (the bone whose children reach the neck;
its chest-level name differs in every family: spine.003, Spine2, spine_03/05, spine01 in
MakeHuman, chestUpper in DAZ, UpperChest in VRM...), and arms are checked to hang below their
clavicle. Without parents, name order decides.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .atomic_file import write_atomically
from .errors import S2AGInputError
from .retarget import SLOTS

SIDE_SLOTS = {"L": ("clavicle.L", "upper_arm.L", "forearm.L"),
              "R": ("clavicle.R", "upper_arm.R", "forearm.R")}
PRESET_FORMAT = "s2ag-bone-map"
PRESET_VERSION = 1

# Ordered aliases (compact cores: words joined, lower case, no side, no index).
NECK_ALIASES = ("neck", "necklower", "neckbase", "necktwist")
HEAD_ALIASES = ("head",)
CHEST_ALIASES = ("upperchest", "chestupper", "chest", "chestlower", "spine", "abdomenupper",
                 "abdomen", "waist", "torso")
CLAVICLE_ALIASES = ("clavicle", "collar", "clav", "shoulder")
UPPER_ARM_ALIASES = ("upperarm", "arm", "shldrbend", "shldr", "uparm", "armupper", "humerus",
                     "shoulder")
FOREARM_ALIASES = ("forearm", "lowerarm", "forearmbend", "lowarm", "armlower", "elbow")

# VRM humanoid keys per slot, best first.
VRM_KEYS = {
    "spine": ("upperchest", "chest", "spine"), "neck": ("neck",), "head": ("head",),
    "clavicle.L": ("leftshoulder",), "upper_arm.L": ("leftupperarm",),
    "forearm.L": ("leftlowerarm",), "clavicle.R": ("rightshoulder",),
    "upper_arm.R": ("rightupperarm",), "forearm.R": ("rightlowerarm",),
}

_KIND_RE = re.compile(r"^(DEF|ORG|MCH)[-_.]", re.IGNORECASE)
_PREFIX_RE = re.compile(r"^(?:mixamorig\d*_|cc_base_|bip0*1[\s_]+|[mf]_avg_|j_bip_c_|j_bip_)",
                        re.IGNORECASE)
_SECONDARY_RE = re.compile(r"^j_(?:sec|adj)_", re.IGNORECASE)   # VRoid hair/cloth helpers
_WORD_RE = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")
_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}
_FLAG_WORDS = {"fk", "ik", "tweak"}


@dataclass(frozen=True)
class BoneName:
    """A bone name taken apart."""

    name: str
    kind: str            # "", "def", "org" or "mch"
    side: str | None     # "L", "R" or None
    core: str            # compact words: "upperarm", "spine", "forearmbend"
    index: int | None    # trailing number: spine.003 -> 3
    flags: frozenset     # "fk", "ik", "tweak"
    secondary: bool = False

    @property
    def key(self):
        """Bones that are copies of one another (ORG-/DEF-/control) share this key."""
        return (self.core, self.side, self.index)

    @property
    def eligible(self) -> bool:
        return self.kind != "mch" and not (self.flags - {"fk"}) and not self.secondary

    @property
    def preference(self) -> int:
        """Lower is better: FK control, plain name, DEF-, ORG-."""
        if "fk" in self.flags:
            return 0
        return {"": 1, "def": 2, "org": 3}.get(self.kind, 9)


def parse_name(name: str) -> BoneName:
    """Take a bone name apart into kind, side, core words and index."""
    s = re.split(r"[:|]", name)[-1]   # namespaces: mixamorig:Hips, Armature|Hips
    kind = ""
    m = _KIND_RE.match(s)
    if m:
        kind, s = m.group(1).lower(), s[m.end():]
    secondary = bool(_SECONDARY_RE.match(s))
    while True:
        m = _PREFIX_RE.match(s)
        if not m or m.end() == len(s):
            break
        s = s[m.end():]
    words = [w.lower() for part in re.split(r"[\s_.\-]+", s) for w in _WORD_RE.findall(part)]
    index = _pop_index(words)
    side = None
    if words and words[-1] in _SIDE_WORDS and len(words) > 1:
        side = _SIDE_WORDS[words.pop()]
    elif words and words[0] in _SIDE_WORDS and len(words) > 1:
        side = _SIDE_WORDS[words.pop(0)]
    if index is None:
        index = _pop_index(words)
    flags = frozenset(w for w in words if w in _FLAG_WORDS)
    core = "".join(w for w in words if w not in _FLAG_WORDS)
    return BoneName(name, kind, side, core, index, flags, secondary)


def _pop_index(words: list) -> int | None:
    if len(words) > 1 and words[-1].isdigit():
        return int(words.pop())
    return None


# --- detection ---------------------------------------------------------------------------------

class _Rig:
    """Parsed names plus the hierarchy, for the detector."""

    def __init__(self, bone_names: Iterable[str], parents: Mapping | None):
        self.names = list(dict.fromkeys(bone_names))
        self.parsed = {n: parse_name(n) for n in self.names}
        # Parents outside the given names are treated as roots (a partial bone list).
        self.parents = ({n: (parents.get(n) if parents.get(n) in self.parsed else None)
                         for n in self.names} if parents else None)
        self.by_key: dict = {}
        for n in self.names:
            self.by_key.setdefault(self.parsed[n].key, []).append(n)

    def depth(self, name: str) -> int:
        if not self.parents:
            return 0
        d, node, seen = 0, self.parents.get(name), set()
        while node is not None and node not in seen:
            seen.add(node)
            d, node = d + 1, self.parents.get(node)
        return d

    def ancestors(self, name: str):
        seen, node = set(), (self.parents or {}).get(name)
        while node is not None and node not in seen:
            seen.add(node)
            yield node
            node = self.parents.get(node)

    def below(self, name: str, ref: str) -> bool:
        """Whether `name` hangs below `ref` or below a copy of it (ORG-/DEF-/control twins)."""
        key = self.parsed[ref].key
        return any(a == ref or self.parsed[a].key == key for a in self.ancestors(name))

    def best_twin(self, name: str) -> str:
        """Among bones sharing this bone's key, the one the animator keys."""
        twins = [n for n in self.by_key[self.parsed[name].key] if self.parsed[n].eligible]
        return min(twins or [name], key=lambda n: (self.parsed[n].preference, self.depth(n)))

    def find(self, aliases, side=None, exclude=(), below=None, lowest_index=True):
        """The best eligible bone whose core is one of aliases (earlier aliases win)."""
        cands = []
        for n in self.names:
            p = self.parsed[n]
            if not p.eligible or p.side != side or n in exclude or p.core not in aliases:
                continue
            structural = 0 if below is None or not self.parents or self.below(n, below) else 1
            idx = -1 if p.index is None else p.index
            cands.append((structural, aliases.index(p.core), p.preference,
                          idx if lowest_index else -idx, self.depth(n), n))
        return min(cands)[-1] if cands else None


def detect(bone_names: Iterable[str], parents: Mapping | None = None,
           vrm_humanoid: Mapping | None = None) -> dict[str, str | None]:
    """slot -> bone name (or None) for a rig's bones.

    bone_names: every bone of the armature. parents: bone -> parent name (or None); strongly
    recommended (it finds the chest-level spine bone and checks the arm chains). vrm_humanoid:
    a VRM humanoid map (keys such as upperChest, leftUpperArm, any case) used first when given.
    """
    rig = _Rig(bone_names, parents)
    out = dict.fromkeys(SLOTS)
    _detect_center(rig, out)
    for side, (clav_slot, upper_slot, fore_slot) in SIDE_SLOTS.items():
        clav = rig.find(CLAVICLE_ALIASES, side)
        upper_aliases = UPPER_ARM_ALIASES
        if clav is not None and rig.parsed[clav].core == "shoulder":
            upper_aliases = tuple(a for a in UPPER_ARM_ALIASES if a != "shoulder")
        upper = rig.find(upper_aliases, side, exclude={clav}, below=clav)
        if clav is not None and upper is not None and rig.parents and rig.below(clav, upper):
            clav = None   # a "shoulder" below the upper arm is not a clavicle
        fore = rig.find(FOREARM_ALIASES, side, exclude={clav, upper}, below=upper)
        out[clav_slot], out[upper_slot], out[fore_slot] = clav, upper, fore
    if vrm_humanoid:
        out.update(_from_vrm(vrm_humanoid, rig))
    return {s: (rig.best_twin(b) if b is not None else None) for s, b in out.items()}


def _detect_center(rig: _Rig, out: dict) -> None:
    neck = rig.find(NECK_ALIASES)
    head = rig.find(HEAD_ALIASES)
    chest = None
    if neck is not None and rig.parents:
        chest = next((a for a in rig.ancestors(neck) if rig.parsed[a].eligible), None)
    if neck is None:
        neck, head, chest = _rigify_numbered_spine(rig, head)
    if chest is None:
        # No hierarchy: the highest-numbered spine-like bone (MakeHuman counts downwards);
        # on a generated Rigify rig the FK spine, not its IK-style "chest" control.
        fk_spine = any(p.core == "spine" and "fk" in p.flags for p in rig.parsed.values())
        chest = rig.find(("spine",) if fk_spine else CHEST_ALIASES,
                         lowest_index=_numbers_run_downwards(rig))
    out["spine"], out["neck"], out["head"] = chest, neck, head


def _rigify_numbered_spine(rig: _Rig, head):
    """Metarig-style spines (spine, spine.001 ... spine.006) carry no neck or head names.

    With parents: the chest is the clavicles' parent, the neck its child in the spine chain and
    the head the last bone of that chain. Without: Rigify's numbering (3 chest, 4 neck, 6 head).
    """
    spine = {n: p for n, p in rig.parsed.items() if p.core == "spine" and p.side is None}
    if not spine:
        return None, head, None
    if rig.parents:
        clav = rig.find(CLAVICLE_ALIASES, "L") or rig.find(CLAVICLE_ALIASES, "R")
        chest = rig.parents.get(clav) if clav else None
        if chest in spine:
            kids = [n for n in spine if rig.parents.get(n) == chest and rig.parsed[n].eligible]
            neck = min(kids, key=lambda n: rig.parsed[n].preference) if kids else None
            last = neck
            while last is not None:
                nxt = [n for n in spine if rig.parents.get(n) == last and rig.parsed[n].eligible]
                if not nxt:
                    break
                last = nxt[0]
            return neck, head or (last if last != neck else None), chest
    by_index = {}
    for n, p in spine.items():
        if p.eligible:
            by_index.setdefault(p.index or 0, []).append(n)
    pick = {i: rig.best_twin(v[0]) for i, v in by_index.items()}
    if 6 in pick and 4 in pick:
        return pick[4], head or pick[6], pick.get(3)
    return None, head, None


def _numbers_run_downwards(rig: _Rig) -> bool:
    """MakeHuman numbers its spine from the top (spine01 under the neck, spine05 at the hips)."""
    return {"spine01", "spine05", "neck01"} <= set(rig.names)


def _from_vrm(humanoid: Mapping, rig: _Rig) -> dict:
    keys = {str(k).lower(): v for k, v in humanoid.items()}
    out = {}
    for slot, wanted in VRM_KEYS.items():
        for k in wanted:
            bone = keys.get(k)
            if isinstance(bone, str) and bone in rig.parsed:
                out[slot] = bone
                break
    return out


# --- mappings ----------------------------------------------------------------------------------

def missing_slots(mapping: Mapping) -> list[str]:
    """The slots with no bone, in SLOTS order."""
    return [s for s in SLOTS if not mapping.get(s)]


def validate_mapping(mapping: Mapping, bone_names: Iterable[str] | None = None) -> dict:
    """A complete slot -> name|None dict; unknown slots, non-strings, unknown bones raise."""
    if not isinstance(mapping, Mapping):
        raise S2AGInputError(f"a bone mapping must be a dict of slot -> bone name; got "
                             f"{type(mapping).__name__}")
    unknown = sorted(str(k) for k in mapping if k not in SLOTS)
    if unknown:
        raise S2AGInputError(f"unknown slot(s) {unknown} in the bone mapping; the slots are "
                             f"{list(SLOTS)}")
    bad = {k: v for k, v in mapping.items() if v is not None and not isinstance(v, str)}
    if bad:
        raise S2AGInputError(f"bone names must be strings or null; got {bad}")
    out = {s: (mapping.get(s) or None) for s in SLOTS}
    if bone_names is not None:
        names = set(bone_names)
        absent = {s: b for s, b in out.items() if b is not None and b not in names}
        if absent:
            raise S2AGInputError(f"the armature has no bone(s) {absent}: map those slots to "
                                 "existing bones or clear them")
    return out


def save_preset(path, mapping: Mapping, rig_name: str, overwrite: bool = False) -> Path:
    """Write a mapping preset as JSON; refuses to replace a file unless overwrite=True."""
    path = Path(path)
    data = {"format": PRESET_FORMAT, "version": PRESET_VERSION, "rig": str(rig_name),
            "slots": validate_mapping(mapping)}
    if path.exists() and not overwrite:
        raise S2AGInputError(f"the preset {path} already exists: choose another name or allow "
                             "overwriting")
    if not path.parent.is_dir():
        raise S2AGInputError(f"the folder {path.parent} does not exist: create it or pick "
                             "another place for the preset")
    text = json.dumps(data, indent=2) + "\n"
    if not overwrite:
        try:   # "x": created only if absent, so a file that appeared meanwhile is never replaced
            with open(path, "x", encoding="utf-8") as f:
                f.write(text)
        except FileExistsError:
            raise S2AGInputError(f"the preset {path} already exists: choose another name") from None
        return path
    # written whole, then moved over: a crash never leaves half a preset
    return write_atomically(path, lambda f: f.write(text), text=True)


def load_preset(path) -> dict[str, str | None]:
    """Read a mapping preset written by save_preset; anything malformed raises S2AGInputError."""
    path = Path(path)
    if not path.is_file():
        raise S2AGInputError(f"the preset {path} does not exist: pick an existing .json preset")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as ex:
        raise S2AGInputError(f"the preset {path} is not valid JSON ({ex}); re-save it") from None
    except RecursionError:
        raise S2AGInputError(f"the preset {path} is nested too deeply to be a bone-map preset; "
                             "re-save it") from None
    if not isinstance(data, dict) or data.get("format") != PRESET_FORMAT:
        raise S2AGInputError(f"{path} is not an S2AG bone-map preset (no \"format\": "
                             f"\"{PRESET_FORMAT}\")")
    if data.get("version") != PRESET_VERSION:
        raise S2AGInputError(f"the preset {path} has version {data.get('version')!r}; this "
                             f"add-on reads version {PRESET_VERSION}")
    slots = data.get("slots")
    if not isinstance(slots, dict):
        raise S2AGInputError(f"the preset {path} has no \"slots\" object")
    try:
        return validate_mapping(slots)
    except S2AGInputError as ex:
        raise S2AGInputError(f"the preset {path}: {ex}") from None
