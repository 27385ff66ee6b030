"""Evaluation audio for `spiketrack listen`: pyroomacoustics shoebox rooms, espeak-ng speech, noise.

Each room (random size, RT60 set by Sabine's formula through `pra.inverse_sabine`) holds the three
arrays at one point 1.0 m above the floor (respeaker4, respeaker6 and stereo, x axes along the
room's x axis), a talker at a random azimuth and 1-4 m (mouth 0-0.5 m above the arrays), four
babble talkers and a fan at random places. The room impulse responses of every source to all 12
microphones are computed once (image source method) and the recordings mixed from them, so every
SNR and noise type of a room shares the same speech image:
  * white: independent Gaussian noise per microphone (sensor noise);
  * babble: four other espeak-ng talkers (other voices and sentences) in the room;
  * fan: a point source of low-passed noise (4th-order Butterworth at 400 Hz) with blade tones.
SNR = mean power of the speech image over its active part / mean power of the noise, both averaged
over the array's microphones. A recording: 1.0-2.0 s of noise, the utterance, 1.0 s of noise.
Noise-only recordings (no talker) of the same kinds measure false wakes.

Directional noise (`--noises dir-band,dir-tones,dir-babble`): a second point source 60-150 degrees
from the talker (either side) and 1.5-3 m from the arrays, playing for the whole recording (a
television, a radio, a fan), on top of the white sensor noise at `--snr`:
  * dir-band: Gaussian noise band-limited to 200-4000 Hz (4th-order Butterworth);
  * dir-tones: music-like notes (a fundamental of 110-880 Hz and 4 harmonics, 0.15-0.6 s each);
  * dir-babble: one espeak-ng talker after another from that one place (a talk show).
Its level is `--dir-snr` dB below the speech (speech image power over its active part / the source's
image power, both over the array's microphones). Its direction, in the array frame, is the case's
`noise_azimuth_deg`. The noise-only recordings of these kinds hold the source and the white sensor
noise 15 dB below it. The directional source's place and signals come from their own random stream
(seeded by `--seed`, the RT60 and the room), so adding these kinds leaves the other cases as they were.

Phrases: `--phrases commands` takes commands with commas ("robot, follow me please") instead of the
default sentences; `--pause S` synthesises each comma-separated part alone and joins them with S
seconds of silence (the pause inside a phrase; default: espeak-ng's own comma pause, about 0.2 s).
`--settle S` puts S more seconds of the noise before each recording's lead (white and dir-* kinds;
the same rooms, talkers and phrases as without it): the listener has heard the room for longer
before the talker speaks, as a robot that has been on for a while has.

Writes OUT/meta.json (every case with its ground truth: azimuth in the array frame, degrees
counter-clockwise from its +x axis; the speech interval at the array, direct-path arrival included)
and 16-bit WAVs. Fixed seed: the same command writes the same files.

  python tests/audio/generate.py --out target/audio-eval --rooms 20 --seed 1   # the report set (26 min on 2 cores)
  python tests/audio/generate.py --fixtures crate/spiketrack/tests/fixtures/audio   # the committed clips
  python tests/audio/generate.py --out target/audio-dir --rooms 6 --rt60 0.3,0.5 --snr 15 --arrays respeaker4 \
      --noises white,dir-band,dir-tones,dir-babble --dir-snr 5,10 --phrases commands --pause 0.4 --noise-minutes 2 --seed 11
"""
import argparse
import json
import os
import subprocess
import tempfile

import numpy as np
import pyroomacoustics as pra
import scipy.io.wavfile as wavfile
import scipy.signal as sps

FS = 16000
C = 343.0
SENTENCES = [
    "hey robot, come here",
    "robot, look at me",
    "turn around please",
    "spiketrack wake up",
    "over here, robot",
    "can you hear me from here",
    "hello robot",
    "follow me now",
    "stop and listen",
    "where are you going",
    "come to the kitchen",
    "please turn toward my voice",
]
COMMANDS = [
    "robot, follow me please",
    "robot, come here",
    "hey robot, turn around",
    "excuse me, robot, look at me",
    "robot, over here, please",
    "okay robot, stop there",
    "robot, follow me",
    "listen, robot, come to the kitchen",
]
VOICES = ["en-us", "en-gb", "en-us+f3", "en-gb+m3", "en-us+f4", "en-gb-scotland", "en-029+f2", "en-gb-x-rp+m5"]


def arrays():
    a = {
        "respeaker4": [[0.0405, 0], [0, 0.0405], [-0.0405, 0], [0, -0.0405]],
        "respeaker6": [[0.0463 * np.cos(np.radians(60 * i)), 0.0463 * np.sin(np.radians(60 * i))] for i in range(6)],
        "stereo": [[-0.05, 0], [0.05, 0]],
    }
    return {k: np.array(v, dtype=float) for k, v in a.items()}


def say(text, voice, speed, pause=None):
    """espeak-ng's `text`, trimmed; with `pause`, each comma-separated part alone, `pause` s apart."""
    if pause is not None and "," in text:
        parts = [say(t.strip(), voice, speed) for t in text.split(",") if t.strip()]
        gap = np.zeros(int(pause * FS))
        return np.concatenate([x for p in parts for x in (p, gap)][:-1])
    with tempfile.TemporaryDirectory() as d:
        f = os.path.join(d, "s.wav")
        subprocess.run(["espeak-ng", "-v", voice, "-s", str(speed), "-w", f, text], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        fs, x = wavfile.read(f)
    x = x.astype(np.float64) / 32768.0
    g = np.gcd(FS, fs)
    x = sps.resample_poly(x, FS // g, fs // g)
    # trim the synthesiser's leading and trailing silence (-45 dB below the peak, 10 ms envelope)
    env = np.convolve(np.abs(x), np.ones(160) / 160, mode="same")
    on = np.nonzero(env > env.max() * 10 ** (-45 / 20))[0]
    return x[on[0]:on[-1] + 1]


def babble_track(rng, seconds, exclude_voice):
    out, n = [], 0
    while n < seconds * FS:
        v = VOICES[rng.integers(len(VOICES))]
        if v == exclude_voice:
            continue
        s = say(SENTENCES[rng.integers(len(SENTENCES))], v, int(rng.integers(140, 190)))
        gap = np.zeros(int(rng.uniform(0.05, 0.3) * FS))
        out += [s, gap]
        n += len(s) + len(gap)
    return np.concatenate(out)[: int(seconds * FS)]


def fan_noise(rng, seconds):
    n = int(seconds * FS)
    b, a = sps.butter(4, 400 / (FS / 2))
    x = sps.lfilter(b, a, rng.standard_normal(n))
    t = np.arange(n) / FS
    bpf = rng.uniform(70, 130)  # blade-pass frequency and two harmonics
    for k, amp in [(1, 0.5), (2, 0.25), (3, 0.1)]:
        x += amp * x.std() * np.sin(2 * np.pi * k * bpf * t + rng.uniform(0, 2 * np.pi))
    x += 0.03 * x.std() * rng.standard_normal(n)  # a little broadband hiss
    return x


def band_noise(rng, seconds):
    b, a = sps.butter(4, [200 / (FS / 2), 4000 / (FS / 2)], btype="band")
    return sps.lfilter(b, a, rng.standard_normal(int(seconds * FS)))


def tones(rng, seconds):
    """Music-like: notes of 0.15-0.6 s, a fundamental of 110-880 Hz with 4 decaying harmonics."""
    n, out = int(seconds * FS), []
    while sum(len(o) for o in out) < n:
        m = int(rng.uniform(0.15, 0.6) * FS)
        t = np.arange(m) / FS
        f0 = 110 * 2 ** rng.uniform(0, 3)
        env = np.minimum(1, t / 0.01) * np.exp(-t / rng.uniform(0.2, 1.0))
        out.append(env * sum(0.6 ** h * np.sin(2 * np.pi * (h + 1) * f0 * t + rng.uniform(0, 6.3)) for h in range(5)))
    return np.concatenate(out)[:n] + 0.01 * rng.standard_normal(n)


def directional_signal(rng, kind, seconds):
    if kind == "dir-band":
        return band_noise(rng, seconds)
    if kind == "dir-tones":
        return tones(rng, seconds)
    return babble_track(rng, seconds, None)


def place(rng, room, centre, margin=0.4):
    while True:
        p = np.array([rng.uniform(margin, room[0] - margin), rng.uniform(margin, room[1] - margin),
                      rng.uniform(1.0, 1.8)])
        if np.hypot(*(p[:2] - centre[:2])) > 0.8:
            return p


class Room:
    """One shoebox with the arrays at `centre` and the RIRs of its sources to all microphones."""

    def __init__(self, rng, rt60, talker_az, talker_dist, drng=None):
        arr = arrays()
        while True:
            dim = np.array([rng.uniform(4, 8), rng.uniform(3.5, 6), rng.uniform(2.5, 3.2)])
            centre = np.array([rng.uniform(1.0, dim[0] - 1.0), rng.uniform(1.0, dim[1] - 1.0), 1.0])
            if talker_az is None:
                break
            src = centre + [talker_dist * np.cos(np.radians(talker_az)), talker_dist * np.sin(np.radians(talker_az)),
                            rng.uniform(0.0, 0.5)]
            if 0.3 < src[0] < dim[0] - 0.3 and 0.3 < src[1] < dim[1] - 0.3:
                break
        absorption, max_order = pra.inverse_sabine(rt60, dim)
        # the image order is capped for time (late reverberation beyond it is weaker than the noise)
        self.room = pra.ShoeBox(dim, fs=FS, materials=pra.Material(absorption), max_order=min(max_order, 25))
        self.slices, mics, at = {}, [], 0
        for name, p in arr.items():
            self.slices[name] = slice(at, at + len(p))
            at += len(p)
            mics += [centre + [x, y, 0.0] for x, y in p]
        self.room.add_microphone_array(np.array(mics).T)
        self.sources = []
        if talker_az is not None:
            self.sources.append(("talker", src))
        for k in range(4):
            self.sources.append((f"babble{k}", place(rng, dim, centre)))
        self.sources.append(("fan", place(rng, dim, centre)))
        self.noise_az = None
        if drng is not None:
            # the directional source: 60-150 degrees from the talker, 1.5-3 m away, inside the room
            for _ in range(1000):
                az = (talker_az if talker_az is not None else 0.0) + drng.choice([-1, 1]) * drng.uniform(60, 150)
                d = drng.uniform(1.5, 3.0)
                p = centre + [d * np.cos(np.radians(az)), d * np.sin(np.radians(az)), drng.uniform(0.0, 0.5)]
                if 0.3 < p[0] < dim[0] - 0.3 and 0.3 < p[1] < dim[1] - 0.3:
                    break
            self.noise_az = float((az + 180) % 360 - 180)
            self.sources.append(("directional", p))
        for _, p in self.sources:
            self.room.add_source(p)
        self.room.compute_rir()
        self.dim, self.centre = dim, centre

    def image(self, source, signal, n):
        """The source's signal at every microphone, `n` samples (M x n)."""
        k = [s for s, _ in self.sources].index(source)
        out = np.zeros((len(self.room.rir), n))
        for m, rirs in enumerate(self.room.rir):
            y = sps.fftconvolve(signal, rirs[k])[:n]
            out[m, : len(y)] = y
        return out

    def direct_delay(self, source, mic):
        k = [s for s, _ in self.sources].index(source)
        return int(np.argmax(np.abs(self.room.rir[mic][k])))


def write(path, x):
    """x: M x n float, written as 16-bit interleaved."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    wavfile.write(path, FS, np.clip(np.round(x.T * 32767), -32768, 32767).astype(np.int16))


def speech_cases(rng, args, out_dir):
    cases = []
    for rt60 in args.rt60:
        for r in range(args.rooms):
            az = float(rng.uniform(-180, 180))
            dist = float(rng.uniform(1, 4))
            voice = VOICES[rng.integers(len(VOICES))]
            phrases = COMMANDS if args.phrases == "commands" else SENTENCES
            text = phrases[rng.integers(len(phrases))]
            speech = say(text, voice, int(rng.integers(140, 190)), args.pause)
            lead = rng.uniform(1.0, 2.0)
            # --settle: that many seconds more of the noise before the lead (its own random stream,
            # so the rooms, talkers and phrases stay those of the same seed without it)
            ns = int(args.settle * FS)
            n0 = int(lead * FS) + len(speech) + FS
            n = ns + n0
            start = ns + int(lead * FS)
            dirs = [k for k in args.noises if k.startswith("dir-")]
            drng = np.random.default_rng([args.seed, int(round(rt60 * 100)), r]) if dirs else None
            room = Room(rng, rt60, az, dist, drng)
            sig = np.zeros(n)
            sig[start: start + len(speech)] = speech
            talker = room.image("talker", sig, n)
            babble = fan = None
            if "babble" in args.noises:
                babble = sum(room.image(f"babble{k}", babble_track(rng, n / FS + 0.5, voice)[:n], n) for k in range(4))
            if "fan" in args.noises:
                fan = room.image("fan", fan_noise(rng, n / FS), n)
            white = rng.standard_normal((talker.shape[0], n0))
            if ns:
                srng = np.random.default_rng([args.seed, int(round(rt60 * 100)), r, 7777])
                white = np.concatenate([srng.standard_normal((talker.shape[0], ns)), white], axis=1)
            directional = {k: room.image("directional", directional_signal(drng, k, n / FS + 0.5)[:n], n) for k in dirs}
            for name, sl in room.slices.items():
                if args.arrays and name not in args.arrays:
                    continue
                d0 = room.direct_delay("talker", sl.start)
                on = (start + d0, start + d0 + len(speech))
                p_s = np.mean(talker[sl, on[0]:on[1]] ** 2)
                kinds = [(k, v) for k, v in [("white", white), ("babble", babble), ("fan", fan)] if k in args.noises]
                for noise_name, noise in kinds + [(k, white) for k in dirs]:
                    p_n = np.mean(noise[sl] ** 2)
                    for snr in args.snr:
                        base = talker[sl] + noise[sl] * np.sqrt(p_s / p_n * 10 ** (-snr / 10))
                        for dsnr in (args.dir_snr if noise_name.startswith("dir-") else [None]):
                            x = base.copy()
                            extra = {}
                            cid = f"{name}_rt{rt60:.1f}_{noise_name}_snr{snr:g}_r{r:03d}"
                            if dsnr is not None:
                                dn = directional[noise_name][sl]
                                x += dn * np.sqrt(p_s / np.mean(dn ** 2) * 10 ** (-dsnr / 10))
                                extra = {"dir_snr_db": dsnr, "noise_azimuth_deg": room.noise_az}
                                cid += f"_d{dsnr:g}"
                            x *= 0.3 / np.max(np.abs(x))
                            f = f"cases/{cid}.wav"
                            write(os.path.join(out_dir, f), x)
                            cases.append({"id": cid, "array": name, "rt60": rt60, "noise": noise_name, "snr_db": snr,
                                          "file": f, "azimuth_deg": az, "distance_m": dist, "voice": voice,
                                          "text": text, "speech_s": [on[0] / FS, on[1] / FS], "seconds": n / FS,
                                          **extra})
            print(f"rt60 {rt60} room {r + 1}/{args.rooms}: {text!r} by {voice} at {az:.1f} deg, {dist:.2f} m", flush=True)
    return cases


def noise_cases(rng, args, out_dir):
    cases = []
    secs = args.noise_minutes * 60
    dirs = [k for k in args.noises if k.startswith("dir-")]
    for rt60 in args.rt60:
        drng = np.random.default_rng([args.seed, int(round(rt60 * 100)), 9999]) if dirs else None
        room = Room(rng, rt60, None, None, drng)
        n = int(secs * FS)
        makers = {
            "white": lambda: rng.standard_normal((len(room.room.rir), n)),
            "babble": lambda: sum(room.image(f"babble{k}", babble_track(rng, secs, None), n) for k in range(4)),
            "fan": lambda: room.image("fan", fan_noise(rng, secs), n),
        }
        parts = {k: f() for k, f in makers.items() if k in args.noises}
        for k in dirs:
            d = room.image("directional", directional_signal(drng, k, secs), n)
            w = drng.standard_normal(d.shape)
            parts[k] = d + w * np.sqrt(np.mean(d ** 2) / np.mean(w ** 2) * 10 ** (-15 / 10))
        for name, sl in room.slices.items():
            if args.arrays and name not in args.arrays:
                continue
            for noise_name, x in parts.items():
                x = x[sl] * (0.1 / np.max(np.abs(x[sl])))
                f = f"noise/{name}_rt{rt60:.1f}_{noise_name}.wav"
                write(os.path.join(out_dir, f), x)
                cases.append({"array": name, "rt60": rt60, "noise": noise_name, "file": f, "seconds": secs,
                              **({"noise_azimuth_deg": room.noise_az} if noise_name.startswith("dir-") else {})})
        print(f"noise-only rt60 {rt60}: {secs:.0f} s", flush=True)
    return cases


def fixtures(out_dir):
    """The committed clips: short, 16 kHz except one stereo clip resampled to 48 kHz."""
    rng = np.random.default_rng(20261218)
    os.makedirs(out_dir, exist_ok=True)
    meta = []
    specs = [("respeaker4", 0.4, "white", 20, 0, "hello robot"), ("respeaker4", 0.4, "babble", 10, 1, "stop and listen"),
             ("respeaker6", 0.4, "fan", 10, 2, "hello robot"), ("stereo", 0.2, "white", 20, 3, "follow me now")]
    for name, rt60, noise_name, snr, k, text in specs:
        az = float(rng.uniform(-180, 180)) if name != "stereo" else float(rng.uniform(20, 160))
        dist = float(rng.uniform(1, 3))
        voice = VOICES[k]
        speech = say(text, voice, 170)
        lead = 0.6
        n = int(lead * FS) + len(speech) + int(0.4 * FS)
        room = Room(rng, rt60, az, dist)
        sig = np.zeros(n)
        sig[int(lead * FS): int(lead * FS) + len(speech)] = speech
        sl = room.slices[name]
        talker = room.image("talker", sig, n)[sl]
        d0 = room.direct_delay("talker", sl.start)
        on = (int(lead * FS) + d0, int(lead * FS) + d0 + len(speech))
        if noise_name == "white":
            noise = rng.standard_normal(talker.shape)
        elif noise_name == "babble":
            noise = sum(room.image(f"babble{j}", babble_track(rng, n / FS + 0.5, voice)[:n], n) for j in range(4))[sl]
        else:
            noise = room.image("fan", fan_noise(rng, n / FS), n)[sl]
        p_s = np.mean(talker[:, on[0]:on[1]] ** 2)
        x = talker + noise * np.sqrt(p_s / np.mean(noise ** 2) * 10 ** (-snr / 10))
        x *= 0.3 / np.max(np.abs(x))
        rate = FS
        if name == "stereo":
            x, rate = sps.resample_poly(x, 3, 1, axis=1), 48000
        f = f"{name}_{noise_name}.wav"
        wavfile.write(os.path.join(out_dir, f), rate, np.clip(np.round(x.T * 32767), -32768, 32767).astype(np.int16))
        # pyroomacoustics' own SRP-PHAT on the same clip, over the speech interval
        srp = peer_doa("SRP", x, rate, arrays()[name], (on[0] * rate // FS, on[1] * rate // FS))
        meta.append({"file": f, "array": name, "rate": rate, "rt60": rt60, "noise": noise_name, "snr_db": snr,
                     "azimuth_deg": az, "distance_m": dist, "text": text, "voice": voice,
                     "speech_s": [on[0] / FS, on[1] / FS], "pra_srp_deg": srp})
        print(f"{f}: {az:.1f} deg, pyroomacoustics SRP {srp:.1f}")
    with open(os.path.join(out_dir, "meta.json"), "w") as fh:
        json.dump({"generator": "tests/audio/generate.py --fixtures", "pyroomacoustics": pra.__version__,
                   "clips": meta}, fh, indent=1)


def peer_doa(algo, x, rate, mics, interval, nfft=None):
    """pyroomacoustics' DOA (`SRP`, `NormMUSIC`) over the STFT frames of `interval` (samples); degrees."""
    nfft = nfft or (512 if rate <= 16000 else 2048)
    seg = x[:, interval[0]:interval[1]]
    hop = nfft // 2
    frames = [np.fft.rfft(seg[:, i:i + nfft] * np.hanning(nfft), axis=1) for i in range(0, seg.shape[1] - nfft, hop)]
    X = np.stack(frames, axis=2)  # M x bins x snapshots
    linear = np.allclose(mics[:, 1], 0)
    grid = np.radians(np.arange(0, 181) if linear else np.arange(0, 360))
    d = pra.doa.algorithms[algo](mics.T, rate, nfft, c=C, num_src=1, azimuth=grid)
    d.locate_sources(X, freq_range=[300.0, 3500.0])
    return float((np.degrees(d.azimuth_recon[0]) + 180) % 360 - 180)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="target/audio-eval")
    ap.add_argument("--rooms", type=int, default=20, help="rooms (= utterances) per RT60")
    ap.add_argument("--rt60", type=lambda s: [float(v) for v in s.split(",")], default=[0.2, 0.4, 0.8])
    ap.add_argument("--snr", type=lambda s: [float(v) for v in s.split(",")], default=[0, 10, 20, 30])
    ap.add_argument("--arrays", type=lambda s: s.split(","), default=None)
    ap.add_argument("--noise-minutes", type=float, default=4.0, help="noise-only minutes per RT60 and noise type")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--noises", type=lambda s: s.split(","), default=["white", "babble", "fan"],
                    help="noise kinds: white, babble, fan, dir-band, dir-tones, dir-babble")
    ap.add_argument("--dir-snr", type=lambda s: [float(v) for v in s.split(",")], default=[5.0, 10.0],
                    help="dB of the directional source below the speech")
    ap.add_argument("--phrases", choices=["sentences", "commands"], default="sentences")
    ap.add_argument("--pause", type=float, default=None, help="seconds of silence at each comma (default: espeak-ng's)")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="seconds of noise added before each recording's 1-2 s lead (white and dir-* kinds only)")
    ap.add_argument("--fixtures", help="write the committed test clips here instead")
    args = ap.parse_args()
    if args.fixtures:
        fixtures(args.fixtures)
        return
    if args.settle and any(k in args.noises for k in ("babble", "fan")):
        raise SystemExit("--settle works with the white and dir-* noises only")
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    cases = speech_cases(rng, args, args.out)
    noise = noise_cases(rng, args, args.out) if args.noise_minutes > 0 else []
    meta = {"generator": "tests/audio/generate.py", "args": vars(args), "pyroomacoustics": pra.__version__,
            "rate": FS, "arrays": {k: v.tolist() for k, v in arrays().items()}, "cases": cases, "noise_only": noise}
    with open(os.path.join(args.out, "meta.json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    print(f"{len(cases)} speech cases, {len(noise)} noise-only recordings in {args.out}")


if __name__ == "__main__":
    main()
