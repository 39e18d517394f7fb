"""Where profiles come from: the shipped engine_profiles/, third-party packs, or a path."""

from __future__ import annotations

import importlib.metadata
import importlib.resources
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gbuftools._toml import read_toml
from gbuftools.channels import suggest
from gbuftools.errors import ProfileError
from gbuftools.profiles.schema import Profile, load_profile_file

ENTRY_POINT_GROUP = "gbuftools.profiles"


@dataclass(frozen=True, slots=True)
class ProfileEntry:
    """One discoverable profile; ``error`` is set when it failed to load."""

    id: str
    path: Path
    origin: str
    profile: Profile | None
    error: str | None


def builtin_profile_dir() -> Path:
    """The shipped profiles: inside the wheel, or the source tree's engine_profiles/.

    The wheel force-includes the top-level ``engine_profiles/`` as
    ``gbuftools/engine_profiles``; an editable install or a source checkout has
    only the top-level folder, one level above the package.
    """
    packaged = Path(str(importlib.resources.files("gbuftools"))) / "engine_profiles"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[2] / "engine_profiles"


def _content_by_id(profile_id: str) -> dict[str, Any]:
    """Raw TOML content of a discoverable profile, for ``extends``.

    The same rule as ``_disable_clashes``: a built-in id is the built-in profile, and
    an id that several pack files give names none of them.
    """
    found: list[tuple[Path, dict[str, Any]]] = []
    for folder in [builtin_profile_dir(), *_pack_folders()]:
        for path in sorted(folder.glob("*.toml")):
            try:
                data = read_toml(path, ProfileError, "profile")
            except ProfileError:
                continue
            if data.get("id") == profile_id:
                if folder == builtin_profile_dir():
                    return data
                found.append((path, data))
    if len(found) > 1:
        raise ProfileError(f"extends: profile id {profile_id!r} is given by several packs "
                           f"({', '.join(str(p) for p, _ in found)}); rename or uninstall all but one")
    if not found:
        raise ProfileError(f"extends: no profile named {profile_id!r}")
    return found[0][1]


def _pack_folders() -> list[Path]:
    out = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            out.append(Path(str(importlib.resources.files(ep.load()))))
        except (Exception, SystemExit):  # broken packs are reported by discover(), not here
            continue
    return out


def _pack_origin(ep: importlib.metadata.EntryPoint) -> str:
    """``pack NAME``, with the distribution that registered it when known, so a user
    can tell which installed package a profile came from."""
    dist = ep.dist
    return f"pack {ep.name} ({dist.name} {dist.version})" if dist is not None else f"pack {ep.name}"


def _scan(folder: Path, origin: str) -> list[ProfileEntry]:
    out = []
    for path in sorted(folder.glob("*.toml")):
        try:
            prof = load_profile_file(path, _content_by_id)
            out.append(ProfileEntry(prof.id, path, origin, prof, None))
        except ProfileError as err:
            out.append(ProfileEntry(path.stem, path, origin, None, str(err)))
    return out


def _disable_clashes(entries: list[ProfileEntry]) -> list[ProfileEntry]:
    """A built-in id always means the built-in profile: a pack profile that reuses one
    is disabled. Two packs giving the same id are both disabled, since which one wins
    would depend on the order of ``sys.path``. Nothing else of those packs is touched."""
    owners: dict[str, list[ProfileEntry]] = {}
    for e in entries:
        if e.profile is not None:
            owners.setdefault(e.id, []).append(e)
    out = []
    for e in entries:
        same = [o for o in owners.get(e.id, []) if o is not e]
        if e.profile is None or e.origin == "built-in" or not same:
            out.append(e)
            continue
        builtin = [o for o in same if o.origin == "built-in"]
        if builtin:
            why = (f"profile id {e.id!r} is the built-in profile's ({builtin[0].path}); the built-in one "
                   "is used and this copy is disabled (give it another id, or `extends` the built-in)")
        else:
            others = ", ".join(f"{o.origin} ({o.path})" for o in same)
            why = (f"profile id {e.id!r} is also given by {others}; every copy is disabled "
                   "until one of them is renamed or uninstalled")
        out.append(ProfileEntry(e.id, e.path, e.origin, None, why))
    return out


def discover() -> list[ProfileEntry]:
    """Every profile: built-in first, then each pack registered under ``gbuftools.profiles``.

    A pack that fails to import is listed as broken with the reason, a profile file
    of a pack that fails to load likewise, and a pack profile whose id clashes with
    another profile is disabled (see ``_disable_clashes``); the others are unaffected.
    """
    entries = _scan(builtin_profile_dir(), "built-in")
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        origin = _pack_origin(ep)
        try:
            target = ep.load()
            folder = Path(str(importlib.resources.files(target)))
        except (Exception, SystemExit) as err:  # a broken third-party pack must not break the rest
            entries.append(ProfileEntry(ep.name, Path(ep.value), origin, None,
                                        f"cannot load entry point {ep.value!r}: {type(err).__name__}: {err}"))
            continue
        entries.extend(_scan(folder, origin))
    return _disable_clashes(entries)


def load_profile(name: str | Path, *, options: dict[str, str] | None = None) -> Profile:
    """Load a profile by id (``"unreal-gbuffer"``) or by path to a TOML file.

    Raises ``ProfileError`` naming the known ids (and the closest one) when
    there is no such profile, or the file and key path when it is invalid.
    """
    as_path = Path(name)
    if as_path.suffix == ".toml" or as_path.exists():
        return load_profile_file(as_path, _content_by_id).with_options(options)
    entries = discover()
    for entry in entries:
        if entry.id == str(name):
            if entry.profile is None:
                raise ProfileError(f"profile {name!r} ({entry.path}) is broken: {entry.error}")
            return entry.profile.with_options(options)
    ids = [e.id for e in entries]
    raise ProfileError(f"no profile named {str(name)!r}{suggest(str(name), ids)}; "
                       f"known: {', '.join(ids) or 'none'} (or give a path to a .toml file)")
