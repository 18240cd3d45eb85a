# SPDX-License-Identifier: GPL-3.0-or-later
"""The speech to animate: a sound strip of the scene's sequencer, or a sound file.

Decoded with Blender's own `aud` (any format Blender plays: WAV, FLAC, MP3, OGG, ...) and
resampled to 16 kHz by the runtime; without `aud` only WAV files can be read.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import bpy
import numpy as np

from ..model_runtime import audio
from ..model_runtime.errors import S2AGInputError
from ..model_runtime.timing import SAMPLE_RATE

try:
    import aud
except ImportError:  # Blender built without Audaspace (e.g. the bpy 4.2 wheel)
    aud = None


@dataclass
class Speech:
    samples: np.ndarray   # mono float32 at 16 kHz: exactly what is heard
    name: str             # the strip's or the file's name, used in the take names
    start_frame: int      # where the speech starts in the scene (the strip's first frame)
    warnings: tuple = ()  # what the user should know about the file (a truncated WAV)

    @property
    def duration_s(self) -> float:
        return len(self.samples) / SAMPLE_RATE


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def sequencer_strips(scene) -> list:
    """All strips of the scene, in meta strips too (`strips_all` since 4.4)."""
    se = scene.sequence_editor
    if se is None:
        return []
    return list(getattr(se, "strips_all", None) or getattr(se, "sequences_all", []))


def sound_strips(scene) -> list:
    return [s for s in sequencer_strips(scene) if s.type == 'SOUND']


def _decode_mono(path: str) -> tuple[np.ndarray, int, str | None]:
    """(mono float32 samples, rate, note) of any file Blender can play; channels that cancel
    out when mixed (one polarity-inverted) give the loudest channel, and the note says so."""
    if not os.path.isfile(path):
        raise S2AGInputError(f"cannot read the audio file {path}: it does not exist; choose a "
                             "sound file (or a sound strip whose file is there) in the S2AG "
                             "panel")
    failure = "Blender was built without audio support"
    if aud is not None:
        try:
            sound = aud.Sound(path)
            rate = int(sound.specs[0])
            mixed, note = np.asarray(sound.rechannel(1).data(), np.float32).reshape(-1), None
            # Every channel is read only where the mix is quiet (long speech costs memory).
            if int(sound.specs[1]) > 1 and audio.is_quiet(mixed):
                mixed, note = audio.mono_mix(np.asarray(sound.data(), np.float32), mixed)
            return mixed, rate, note
        except Exception as exc:  # aud.error: an unknown or corrupt format
            failure = f"it cannot be decoded ({exc})"
    if path.lower().endswith(".wav"):
        try:
            samples, rate = audio.read_wav(path)  # the runtime's reader names a WAV's problem
            mono, note = audio.mono_mix(samples)
            return mono, rate, note
        except S2AGInputError:
            raise
        except Exception:  # the stdlib `wave` module trips over some corrupt headers
            failure = "it is a corrupt WAV file"
    raise S2AGInputError(f"cannot read the audio file {path}: {failure}; choose a sound file "
                         "Blender can play (WAV, FLAC, MP3, OGG)")


def _checked_16k(signal: np.ndarray, rate: int, what: str) -> np.ndarray:
    try:
        audio.validate_speech(signal, rate)
    except S2AGInputError as exc:
        raise S2AGInputError(f"{what}: {exc}") from None
    return audio.to_16k(signal, rate)


def from_file(path: str, start_frame: int) -> Speech:
    path = bpy.path.abspath(path)
    if not path:
        raise S2AGInputError("no audio file is chosen; pick a sound file (or a sound strip) in "
                             "the S2AG panel")
    signal, rate, mix_note = _decode_mono(path)
    return Speech(_checked_16k(signal, rate, f"the audio file {path}"),
                  bpy.path.display_name_from_filepath(path), int(start_frame),
                  _file_warnings(path, mix_note))


def _strip_path(strip) -> tuple[str, str | None]:
    """(path to decode, temporary file to remove afterwards or None)."""
    sound = strip.sound
    if sound is None:
        raise S2AGInputError(f"the sound strip '{strip.name}' has no sound; choose another strip")
    if sound.packed_file is not None:  # packed into the .blend: aud reads files only
        suffix = os.path.splitext(sound.filepath)[1] or ".wav"
        fd, tmp = tempfile.mkstemp(prefix="s2ag_", suffix=suffix)
        with os.fdopen(fd, "wb") as f:
            f.write(sound.packed_file.data)
        return tmp, tmp
    return bpy.path.abspath(sound.filepath, library=sound.library), None


def from_strip(scene, strip) -> Speech:
    """The part of the strip that plays: trimmed ends and the sound offset respected."""
    path, tmp = _strip_path(strip)
    try:
        signal, rate, mix_note = _decode_mono(path)
        warnings = _file_warnings(path, mix_note)
    finally:
        if tmp:
            os.unlink(tmp)
    fps = scene_fps(scene)
    offset_s = (strip.frame_final_start - strip.frame_start) / fps
    offset_s += float(getattr(strip, "sound_offset", 0.0))
    length_s = (strip.frame_final_end - strip.frame_final_start) / fps
    first = max(0, int(round(offset_s * rate)))
    what = f"the sound strip '{strip.name}' ({path})"
    if first >= len(signal):
        raise S2AGInputError(f"{what} starts {offset_s:.2f} s into its sound, past the sound's "
                             f"end at {len(signal) / rate:.2f} s, so nothing of it plays; set "
                             "its sound offset (or trim) back within the sound")
    if getattr(strip, "frame_offset_end", 0) <= 0:
        # Not trimmed at its end: it plays its sound to the end. Blender rounds the strip to
        # whole frames, which cuts up to half a frame off (0.4 s of 1.4 s at 1 fps).
        heard = signal[first:]
    else:
        heard = signal[first:first + int(round(length_s * rate))]
    return Speech(_checked_16k(heard, rate, what), strip.name, int(strip.frame_final_start),
                  warnings)


def _file_warnings(path: str, mix_note: str | None = None) -> tuple:
    note = audio.wav_truncation(path) if path.lower().endswith(".wav") else None
    return tuple(n for n in (note, mix_note and f"{path}: {mix_note}") if n)


def gather(scene, settings) -> Speech:
    """The speech the settings point at, or S2AGInputError saying what to choose."""
    if settings.audio_source == 'FILE':
        return from_file(settings.audio_file, scene.frame_current)
    name = settings.sound_strip
    strips = {s.name: s for s in sound_strips(scene)}
    if not name and len(strips) == 1:
        name = next(iter(strips))  # the only sound in the scene: no need to pick it
    if not name:
        hint = ("pick one in the S2AG panel" if strips else
                "add one in the Video Sequencer (Add > Sound) or choose an audio file")
        raise S2AGInputError(f"no sound strip is chosen; {hint}")
    if name not in strips:
        raise S2AGInputError(f"the scene has no sound strip named '{name}'; pick an existing "
                             "sound strip in the S2AG panel")
    strip = strips[name]
    if strip.mute:
        raise S2AGInputError(f"the sound strip '{name}' is muted; unmute it or pick another")
    return from_strip(scene, strip)
