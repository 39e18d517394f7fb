"""Cryptomatte ids as ground truth: MurmurHash3 names, their float32 form, manifests and layer discovery.

Cryptomatte (Psyop specification 1.1, as Blender's ``cryptomatte.cc``, Unreal's
Movie Render Queue and Nuke write it) stores per pixel a ranked list of (id,
coverage) pairs in layers ``<name>00``, ``<name>01``, … whose four channels are
(id rank 2k, coverage rank 2k, id rank 2k+1, coverage rank 2k+1), ranks ordered
by coverage, highest first. An id is the MurmurHash3_x86_32 (seed 0) of an
object or material name, made into a normal float32 by clamping its exponent
bits to [1, 254], and stored bit for bit. The EXR header describes each layer
under ``cryptomatte/<key>/``: ``name``, ``hash``, ``conversion`` and the
manifest (``manifest``, JSON name → 8 hex digits, or ``manif_file``, a sidecar
JSON file).

gbuftools reads rank 0 only: each pixel belongs to its dominant id, so an edge
pixel that two objects share goes wholly to the one covering more of it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.errors import CaptureError

HASH = "MurmurHash3_32"
CONVERSION = "uint32_to_float32"
PREFIX = "cryptomatte/"
CHANNEL_ORDER = ("r", "g", "b", "a")

_C1 = 0xCC9E2D51
_C2 = 0x1B873593
_MASK = 0xFFFFFFFF
_HEX = re.compile(r"[0-9a-fA-F]{1,8}")


def _rotl(x: int, r: int) -> int:
    return ((x << r) | (x >> (32 - r))) & _MASK


def murmurhash3_32(data: str | bytes, seed: int = 0) -> int:
    """MurmurHash3_x86_32 of ``data`` (a str is hashed as its UTF-8 bytes), as an unsigned int.

    Austin Appleby's public-domain algorithm: 4-byte little-endian blocks mixed
    with the constants c1, c2, rotations 15 and 13, ``h * 5 + 0xe6546b64``; the
    1-3 tail bytes; then the length and the fmix32 avalanche.
    """
    key = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    n = len(key)
    h = seed & _MASK
    full = n - n % 4
    for i in range(0, full, 4):
        k = int.from_bytes(key[i:i + 4], "little")
        k = (k * _C1) & _MASK
        k = _rotl(k, 15)
        k = (k * _C2) & _MASK
        h ^= k
        h = _rotl(h, 13)
        h = (h * 5 + 0xE6546B64) & _MASK
    tail = key[full:]
    if tail:
        k = int.from_bytes(tail, "little")
        k = (k * _C1) & _MASK
        k = _rotl(k, 15)
        k = (k * _C2) & _MASK
        h ^= k
    h ^= n
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & _MASK
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & _MASK
    h ^= h >> 16
    return h


def to_float_bits(value: int) -> int:
    """The bits of the float32 a Cryptomatte writer stores for a 32-bit hash.

    Sign and mantissa are kept; the exponent bits are clamped to [1, 254], so the
    float is never zero, denormal, infinite or NaN (Blender's
    ``BKE_cryptomatte_hash_to_float``; the specification's flip of one exponent
    bit gives the same result on exponents 0 and 255). Idempotent, so a manifest
    holding either the raw hash (Blender) or the converted bits (the
    specification's reference) maps to the same value.
    """
    value &= _MASK
    exponent = min(max((value >> 23) & 0xFF, 1), 254)
    return (value & 0x807FFFFF) | (exponent << 23)


def name_id(name: str) -> int:
    """The stored id (float32 bits as an unsigned int) of an object or material name."""
    return to_float_bits(murmurhash3_32(name))


def to_float(value: int) -> float:
    """The float32 value a writer stores for a 32-bit hash."""
    return float(np.array([to_float_bits(value)], np.uint32).view(np.float32)[0])


def layer_key(name: str) -> str:
    """The metadata key Blender gives a layer: the first 7 hex digits of the name's hash."""
    return f"{murmurhash3_32(name):08x}"[:7]


@dataclass(frozen=True, slots=True)
class CryptoLayer:
    """One Cryptomatte layer of a file: its header entries and its file channels by rank pair.

    ``channels`` holds, per layer index (``00``, ``01``, …), the four file
    channels in (r, g, b, a) order; a rank's id is channel 0 or 2 of its pair.
    """

    key: str
    name: str
    hash: str
    conversion: str
    manifest: str | None
    manif_file: str | None
    channels: tuple[tuple[str, ...], ...]

    @property
    def ranks(self) -> int:
        return 2 * len(self.channels)

    def id_channel(self, rank: int) -> str:
        return self.channels[rank // 2][2 * (rank % 2)]

    def coverage_channel(self, rank: int) -> str:
        return self.channels[rank // 2][2 * (rank % 2) + 1]


def _entries(attributes: Mapping[str, str]) -> dict[str, dict[str, str]]:
    """``cryptomatte/<key>/<field>`` attributes grouped by key."""
    out: dict[str, dict[str, str]] = {}
    for attr, value in attributes.items():
        if not attr.startswith(PREFIX):
            continue
        key, _, field = attr[len(PREFIX):].partition("/")
        if key and field:
            out.setdefault(key, {})[field] = value
    return out


def _layer_channels(name: str, channel_names: Iterable[str]) -> tuple[tuple[str, ...], ...]:
    """The file channels of layer ``name``: ``<name>NN.<r|g|b|a>`` in any case, after
    any multi-part prefix, grouped by NN in order."""
    pattern = re.compile(rf"(?:^|.*\.){re.escape(name)}(\d\d)\.([rgbaRGBA])\Z")
    found: dict[int, dict[str, str]] = {}
    for ch in channel_names:
        m = pattern.match(ch)
        if m:
            found.setdefault(int(m[1]), {})[m[2].lower()] = ch
    groups = []
    for index in sorted(found):
        comps = found[index]
        if set(comps) != set(CHANNEL_ORDER):
            continue
        groups.append(tuple(comps[c] for c in CHANNEL_ORDER))
    return tuple(groups)


def discover_layers(attributes: Mapping[str, str], channel_names: Iterable[str], *,
                    source: str = "") -> list[CryptoLayer]:
    """Every Cryptomatte layer a file's header declares, with its channels.

    Raises ``CaptureError`` when a layer uses another hash or conversion than
    the specification's, which this decoder cannot reproduce.
    """
    names = list(channel_names)
    layers = []
    for key, fields in sorted(_entries(attributes).items()):
        if "name" not in fields:
            continue
        hash_name = fields.get("hash", HASH)
        conversion = fields.get("conversion", CONVERSION)
        where = f"{source}: " if source else ""
        if hash_name != HASH:
            raise CaptureError(f"{where}Cryptomatte layer {fields['name']!r} ({PREFIX}{key}/hash) uses "
                               f"hash {hash_name!r}; only {HASH!r} is supported")
        if conversion != CONVERSION:
            raise CaptureError(f"{where}Cryptomatte layer {fields['name']!r} ({PREFIX}{key}/conversion) "
                               f"uses {conversion!r}; only {CONVERSION!r} is supported")
        layers.append(CryptoLayer(key, fields["name"], hash_name, conversion, fields.get("manifest"),
                                  fields.get("manif_file"), _layer_channels(fields["name"], names)))
    return layers


def layer_of(channel: str, layers: Iterable[CryptoLayer]) -> tuple[CryptoLayer, int] | None:
    """The layer and rank whose id ``channel`` (a file channel name) holds, or None."""
    for layer in layers:
        for index, group in enumerate(layer.channels):
            if channel == group[0]:
                return layer, 2 * index
            if channel == group[2]:
                return layer, 2 * index + 1
    return None


def parse_manifest(text: str, source: str) -> dict[str, int]:
    """A manifest's JSON (name → hex id) as name → stored id (float32 bits, clamped).

    The hex may be the raw hash (Blender) or the converted float's bits (the
    specification): both map to the same stored id.
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise CaptureError(f"{source}: Cryptomatte manifest is not valid JSON: {err}") from err
    if not isinstance(data, dict):
        raise CaptureError(f"{source}: Cryptomatte manifest must be a JSON object of name → hex id, "
                           f"found {type(data).__name__}")
    out = {}
    for name, value in data.items():
        if not isinstance(value, str) or not _HEX.fullmatch(value):
            raise CaptureError(f"{source}: Cryptomatte manifest entry {name!r}: expected up to 8 hex "
                               f"digits, found {value!r}")
        out[name] = to_float_bits(int(value, 16))
    return out


def sidecar_of(layer: CryptoLayer, image_path: Path) -> Path | None:
    """The sidecar file a layer's manifest is read from (``manif_file``, relative to the image's
    folder), or None when the header holds the manifest or there is none."""
    if layer.manifest is not None or layer.manif_file is None:
        return None
    sidecar = Path(layer.manif_file)
    return sidecar if sidecar.is_absolute() else Path(image_path).parent / sidecar


def manifest(layer: CryptoLayer, image_path: Path) -> dict[str, int] | None:
    """The layer's names → stored ids, from the header or the sidecar file; None if it has neither.

    A relative ``manif_file`` is taken relative to the image's folder.
    """
    if layer.manifest is not None:
        return parse_manifest(layer.manifest, f"{image_path}: {PREFIX}{layer.key}/manifest")
    sidecar = sidecar_of(layer, image_path)
    if sidecar is None or layer.manif_file is None:
        return None
    try:
        text = sidecar.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CaptureError(f"{image_path}: Cryptomatte layer {layer.name!r} names its manifest "
                           f"{layer.manif_file!r} ({PREFIX}{layer.key}/manif_file), which cannot be "
                           f"read as {sidecar}: {getattr(err, 'strerror', None) or err}") from err
    return parse_manifest(text, str(sidecar))


def encode_layer(name: str, ids: Iterable[AnyArray], coverage: Iterable[AnyArray], *,
                 names: Iterable[str], manifest_file: str | None = None,
                 uppercase: bool = False) -> tuple[dict[str, AnyArray], dict[str, str], str]:
    """The file channels and header attributes of one Cryptomatte layer, as a renderer writes them.

    ``ids`` and ``coverage`` give one (H, W) array per rank (ids as stored
    uint32 bits, from :func:`name_id`); odd rank counts are padded with an
    empty rank. The manifest lists ``names`` with their raw hashes (as Blender
    writes it); with ``manifest_file`` the header names that sidecar instead and
    the manifest's JSON is returned for the caller to write there. Returns
    (channels, attributes, manifest JSON).
    """
    ids, coverage = list(ids), list(coverage)
    if len(ids) != len(coverage) or not ids:
        raise ValueError("encode_layer: give one coverage array per id array, at least one rank")
    if len(ids) % 2:
        ids.append(np.zeros_like(ids[0], dtype=np.uint32))
        coverage.append(np.zeros_like(coverage[0], dtype=np.float32))
    letters = [c.upper() for c in CHANNEL_ORDER] if uppercase else list(CHANNEL_ORDER)
    channels: dict[str, AnyArray] = {}
    for index in range(len(ids) // 2):
        pair = (ids[2 * index], coverage[2 * index], ids[2 * index + 1], coverage[2 * index + 1])
        for letter, (i, arr) in zip(letters, enumerate(pair), strict=True):
            arr = np.ascontiguousarray(arr)
            value = arr.astype(np.uint32).view(np.float32) if i % 2 == 0 else arr.astype(np.float32)
            channels[f"{name}{index:02d}.{letter}"] = value
    text = json.dumps({n: f"{murmurhash3_32(n):08x}" for n in names}, ensure_ascii=False,
                      separators=(",", ":"))
    key = layer_key(name)
    attributes = {f"{PREFIX}{key}/name": name, f"{PREFIX}{key}/hash": HASH,
                  f"{PREFIX}{key}/conversion": CONVERSION}
    if manifest_file is None:
        attributes[f"{PREFIX}{key}/manifest"] = text
    else:
        attributes[f"{PREFIX}{key}/manif_file"] = manifest_file
    return channels, attributes, text


__all__ = ["CONVERSION", "HASH", "CryptoLayer", "discover_layers", "encode_layer", "layer_key", "layer_of",
           "manifest", "murmurhash3_32", "name_id", "parse_manifest", "sidecar_of", "to_float", "to_float_bits"]
