"""Write demo files: people playing from the keyboard, or policies, into the HDF5 format.

- `recorder.keys`: pressed keys -> (horizontal, vertical, fire) -> one of the 18 ALE actions
  (or a gym game's action); the key maps, default speeds and their reasons shown by
  `dqfd record --help` and the start screen.
- `recorder.play`: `KeyboardRecorder`, the pygame game loop (every emulator frame drawn at
  60 x speed frames/s, pause on P or focus loss / discard / save / quit, HUD).
- `recorder.display`: the window (the zoom that fits the screen, HUD bar, start, pause and
  press-a-key screens) and the check that there is a display at all.
- `recorder.saver`: `BackgroundWriter`, episodes written in a thread so the window never waits.
- `recorder.headless`: `--policy` spellings and recording a policy with no window.
- `recorder.scripted`: hand-written demonstrators (CartPole, MountainCar, Breakout from RAM).

This package depends on `datasets` only; a trained agent comes in as a policy callable.
"""
