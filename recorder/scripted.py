"""Scripted demonstrators: policies written by hand that play far better than random.

`make_scripted(name, env)` returns a policy `(obs, info) -> action` for `env` (made by the
environment factory); Atari demonstrators read the emulator's RAM through `env.ale`.

The Atari ones act on what a player sees (the ball, the paddle and their motion; the cars in
the lanes) and are written for the factory's defaults: frame skip 4, no sticky actions.
RAM addresses come from AtariARI's annotations (Anand et al. 2019,
github.com/mila-iqia/atari-representation-learning, atariari/benchmark/ram_annotations.py)
where it has them, and otherwise from comparing RAM with the screen frame by frame.

`GAMES`, at the end, is the registry: one `GameEntry` (recorder/games.py) per game, with the
demonstrator, the RAM it reads and, for the simulated people of recorder/human.py, what a
person sees late and with noise, the noise scale, the human tester's score and how a person
plays it (Pong's planner among held keys, `_pong_for_people`; Boxing's looser punch cue).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from datasets.episode import Policy
from recorder.games import Ball, Cars, GameEntry, Human, Opponent, reflect, registry


def cartpole(env: Any) -> Policy:
    """Push the cart toward the side the pole is falling to (PD on angle and angular rate)."""

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        x, x_dot, theta, theta_dot = obs
        return int(theta + 0.5 * theta_dot + 0.01 * x + 0.1 * x_dot > 0)

    return act


def mountaincar(env: Any) -> Policy:
    """Pump energy: accelerate in the direction of motion (0 = left, 2 = right)."""

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        position, velocity = obs
        return 2 if velocity >= 0 else 0

    return act


def _action_ids(env: Any, *names: str) -> list[int]:
    """Action ids of ALE action names in `env`'s action set (full or minimal)."""
    from ale_py import Action

    action_set = list(env._action_set)
    return [action_set.index(Action[name]) for name in names]


# Breakout RAM (found by comparing RAM with the screen): paddle x at 72, ball x at 99 and
# ball y at 101 (0 while no ball is in play), score (low byte) at 84. In RAM units the paddle
# is centred under the ball when paddle = ball_x - 9; the ball reaches the paddle's top at
# y = 180; its x stays in 57..198 between the walls.
BREAKOUT_PADDLE, BREAKOUT_BALL_X, BREAKOUT_BALL_Y, BREAKOUT_SCORE = 72, 99, 101, 84
_BK_LEFT_WALL, _BK_RIGHT_WALL, _BK_PADDLE_Y, _BK_DEADBAND = 57, 198, 180, 10
# Where under the paddle to catch the ball. A deterministic player can fall into a loop that
# hits no brick; after `_BK_STALL` steps without points it moves on to the next offset, with
# a narrower dead band so that the offset changes where the ball meets the paddle (with the
# wide one a loop lasted 8,000 steps).
_BK_OFFSETS, _BK_STALL, _BK_STALL_DEADBAND = (-9, -3, -15, -6, -12), 300, 3


def breakout(env: Any) -> Policy:
    """Move the paddle to where the falling ball will cross the paddle's row; else FIRE.

    The landing point is extrapolated from the ball's motion over the last step, with
    reflections off the side walls; a dead band stops the paddle from jittering. The idle
    action is FIRE, not NOOP: FIRE changes nothing while a ball is in play (the RAM stays
    byte for byte that of NOOP), and with no ball it serves. So the serve is what the
    demonstrator does whenever it waits, on a screen with no ball or a ball it is already
    under, and a network that copies it serves too (with NOOP as the idle action FIRE was
    one action per life, 0.2%). Scores 332-359 per game (a random policy: about 2).
    """
    fire, right, left = _action_ids(env, "FIRE", "RIGHT", "LEFT")
    state = {"x": -1, "y": -1, "score": -1, "stall": 0, "offset": 0, "frame": 1 << 62}

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        ram = env.ale.getRAM()
        paddle = int(ram[BREAKOUT_PADDLE])
        x, y = int(ram[BREAKOUT_BALL_X]), int(ram[BREAKOUT_BALL_Y])
        frame = int(info.get("frame", 0))
        if frame <= state["frame"]:  # the emulator's frame count went back: a new episode
            state.update(x=-1, y=-1, score=-1, stall=0, offset=0)
        state["frame"] = frame
        if int(ram[BREAKOUT_SCORE]) != state["score"]:
            state.update(score=int(ram[BREAKOUT_SCORE]), stall=0)
        else:
            state["stall"] += 1
            if state["stall"] % _BK_STALL == 0:
                state["offset"] += 1
        if y == 0:  # no ball in play: serve
            state.update(x=-1, y=-1)
            return fire
        target = float(x)
        if state["y"] >= 0 and y > state["y"]:  # falling: predict the crossing of the paddle row
            dx, dy = x - state["x"], y - state["y"]
            target = reflect(x + dx * (_BK_PADDLE_Y - y) / dy, _BK_LEFT_WALL, _BK_RIGHT_WALL)
        state.update(x=x, y=y)
        target += _BK_OFFSETS[state["offset"] % len(_BK_OFFSETS)]
        band = _BK_DEADBAND if state["stall"] < _BK_STALL else _BK_STALL_DEADBAND
        if paddle < target - band:
            return right
        if paddle > target + band:
            return left
        return fire

    return act


# Pong RAM (AtariARI: 51, 49, 54, 13, 14; the rest from RAM traces beside the screen):
# our paddle's y at 51 (38 = top .. 203 = bottom; it covers screen rows y-13 .. y+2), ball x
# at 49 and ball y at 54 (0 while no ball is in play; the ball covers rows y-14 .. y-11),
# scores at 13 (the computer) and 14 (us). RIGHT moves our paddle up, LEFT down.
PONG_PADDLE, PONG_BALL_X, PONG_BALL_Y = 51, 49, 54
# The ball moves exactly one unit of x per frame; at x = 188 our paddle returns it when
# ball_y - paddle_y is in -2..16, else the point is lost. Where it hits decides the return:
# -2..0 steep up, 1..4 shallow up, 5..8 flat, 9..11 shallow down, 12..16 steep down. The
# computer returns flat and shallow balls for ever (rallies of thousands of steps, no points);
# it misses steep ones sent across the court, so the demonstrator aims the top edge (0) at
# a ball arriving in the lower half (y > 125) and the bottom edge (15) at one in the upper half.
_PG_HIT_X, _PG_WALLS, _PG_MID_Y, _PG_EDGES = 188, (44.5, 205.5), 125, (0, 15)
_PG_FOLLOW, _PG_IDLE_Y = 7, 118  # paddle y = ball y - 7 is centred on the ball
# The paddle's momentum. The ROM smooths the paddle controller (a potentiometer that ALE moves
# 5.75 units per frame while RIGHT or LEFT is held, clamped to 10..203): on every even episode
# frame, y += (pot one frame earlier - y) / 2, clamped to 38..203. Fitted to per-frame RAM
# traces under random held actions (mean error about 1 unit); the demonstrator keeps its own
# estimate of the pot and corrects it each step by twice the paddle's observed error.
_PG_POT_SPEED, _PG_POT, _PG_Y = 5.75, (10.0, 203.0), (38.0, 203.0)
_PG_PLAN_STEPS = 8  # within this many steps of the hit, plan the moves exactly


def _pong_paddle(
    y: float, pot: float, pot_prev: float, moves: np.ndarray, frames: int, phase: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, pot, pot one frame earlier) after `frames` frames, for each row of `moves`.

    `moves[i, k]` is -1 (up), 0 or +1 (down) for step k of plan i (4 frames a step; none after
    the plan ends); the paddle follows the pot on frames f with f % 2 == phase.
    """
    n = moves.shape[0]
    y_, pot_, prev = np.full(n, y), np.full(n, pot), np.full(n, pot_prev)
    for f in range(frames):
        k = f // 4
        prev = pot_
        if k < moves.shape[1]:
            pot_ = np.clip(pot_ + moves[:, k] * _PG_POT_SPEED, *_PG_POT)
        if f % 2 == phase:
            y_ = np.clip(y_ + 0.5 * (prev - y_), *_PG_Y)
    return y_, pot_, prev


def _pong_plans(steps: int) -> np.ndarray:
    """Candidate move sequences over `steps` steps: wait, move one way, pause, move back a bit.

    Rows with fewer moves come first, so the first of equally good plans moves least.
    """
    plans = {(0,) * steps}
    for u in (-1, 1):
        for wait in range(steps):
            for run in range(1, steps - wait + 1):
                for pause in range(3):
                    for back in range(3):
                        seq = (0,) * wait + (u,) * run + (0,) * pause + (-u,) * back
                        plans.add((seq + (0,) * steps)[:steps])
    return np.array(sorted(plans, key=lambda p: (sum(map(abs, p)), p)), np.float64)


_PONG_PLANS = {n: _pong_plans(n) for n in range(1, _PG_PLAN_STEPS + 1)}


def pong(env: Any) -> Policy:
    """Predict where the ball will reach our paddle and plan the paddle's moves to meet it.

    The ball's path is extrapolated with its bounces off the top and bottom walls; the
    paddle's is simulated with its momentum (above), and within 8 steps of the hit the
    demonstrator takes the first move of the plan that puts the aimed edge of the paddle on
    the ball. While the ball moves away the paddle follows its height. Wins 21-0 on every seed
    tried (a random policy: about -20.7).
    """
    noop, up, down = _action_ids(env, "NOOP", "RIGHT", "LEFT")
    ale = env.ale
    s: dict[str, Any] = {"frame": 1 << 62}

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        ram = ale.getRAM()
        y, bx, by = int(ram[PONG_PADDLE]), int(ram[PONG_BALL_X]), int(ram[PONG_BALL_Y])
        frame = int(info.get("frame", 0))
        if frame <= s["frame"]:  # a new episode
            s.update(y=float(y), pot=float(y), prev=float(y), ball=None, seg=None)
        s["frame"] = frame
        phase = (ale.getEpisodeFrameNumber() + 1) % 2
        error = 2.0 * (y - s["y"])
        s.update(
            y=float(y),
            pot=float(np.clip(s["pot"] + error, *_PG_POT)),
            prev=float(np.clip(s["prev"] + error, *_PG_POT)),
        )
        target, frames = float(_PG_IDLE_Y), None
        last, s["ball"] = s["ball"], ((bx, by) if by else None)
        if not by:
            s["seg"] = None
        elif last is not None:
            dx, dy = bx - last[0], by - last[1]
            # The ball's path since its last bounce: [x, y, x direction, y direction, speed]
            seg = s["seg"]
            if seg is None or np.sign(dx) != seg[2]:  # served or hit by a paddle
                seg = s["seg"] = [bx, by, np.sign(dx), np.sign(dy), None]
            elif dy and seg[3] and np.sign(dy) != seg[3]:  # off a wall: same speed, turned
                seg = s["seg"] = [bx, by, seg[2], np.sign(dy), None if seg[4] is None else -seg[4]]
            if not seg[3]:
                seg[3] = np.sign(dy)
            n = abs(bx - seg[0])
            if n >= 4:
                seg[4] = (by - seg[1]) / n
            vy = seg[4] if seg[4] is not None else dy / max(abs(dx), 1)
            if 0 < dx and bx < _PG_HIT_X:
                frames = _PG_HIT_X - bx
                ball_at_hit = reflect(by + vy * frames, *_PG_WALLS)
                target = ball_at_hit - _PG_EDGES[int(ball_at_hit <= _PG_MID_Y)]
            elif dx < 0:
                target = by - _PG_FOLLOW
        if frames is not None and frames <= 4 * _PG_PLAN_STEPS:
            plans = _PONG_PLANS[(frames + 3) // 4]
            at_hit = _pong_paddle(s["y"], s["pot"], s["prev"], plans, frames, phase)[0]
            best = np.argmin(np.abs(at_hit - target) + 0.01 * np.abs(plans).sum(1))
            move = int(plans[best, 0])
        else:  # far from a hit: bring the pot, where the paddle comes to rest, near the target
            pots = np.clip(s["pot"] + 4 * _PG_POT_SPEED * np.array([-1, 0, 1]), *_PG_POT)
            move = int(np.argmin(np.abs(pots - target))) - 1
        y_, pot, prev = _pong_paddle(s["y"], s["pot"], s["prev"], np.array([[move]]), 4, phase)
        s.update(y=float(y_[0]), pot=float(pot[0]), prev=float(prev[0]))
        return down if move > 0 else up if move < 0 else noop

    return act


# Pong for the simulated people (recorder/human.py): the same planning among held keys only.
def _hold_plans(steps: int, key: int, forced: int, hold: int) -> np.ndarray:
    """The move sequences over `steps` steps that a player holding keys can make.

    Moves are -1 (up), 0 (no key), +1 (down). The player keeps `key` for `forced` steps
    (a hold under way), then for c >= 0 more, then changes to another move for at least
    `hold` steps, then may change once more (to the end). Rows with fewer moves come first.
    """
    forced = min(forced, steps)
    head = (key,) * forced
    plans = {(key,) * steps}
    for c in range(steps - forced + 1):
        for a in {-1, 0, 1} - {key}:
            for run in range(hold, steps - forced - c + hold + 1):
                seq = head + (key,) * c + (a,) * run
                plans.add((seq + (a,) * steps)[:steps])
                if len(seq) < steps:
                    plans.update((seq + (b,) * steps)[:steps] for b in {-1, 0, 1} - {a})
    return np.array(sorted(plans, key=lambda p: (sum(map(abs, p)), p)), np.float64)


_HOLD_PLANS: dict[tuple[int, int, int, int], np.ndarray] = {}
_PG_HUMAN_PLAN_STEPS = 12  # within this many steps of the hit, plan the moves exactly


def _pong_for_people(env: Any, player: Any) -> Policy:
    """Pong as a person plays it: the scripted demonstrator's plan, made of held keys.

    The scripted demonstrator's exact plans rely on one-step moves (a two-step tap moves the
    paddle's controller 46 units, the paddle's reach is 19), and with taps of 2+ steps it
    loses every point. This player plans as it does (the paddle simulated with its momentum
    model, `_pong_paddle`, from the keys the player pressed; the paddle's edge aimed at where
    the ball will arrive, for a steep return), but only among the plans a person holding
    keys can make (`_hold_plans`: the hold under way, then changes that last at least the
    player's next drawn hold). Far from a hit it brings the paddle's resting place to the
    target, moving now rather than later. The ball is what the perception model sees.
    """
    noop, up, down = _action_ids(env, "NOOP", "RIGHT", "LEFT")
    ale = env.ale
    s: dict[str, Any] = {"frame": 1 << 62}

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        ram = ale.getRAM()
        y, bx, by = int(ram[PONG_PADDLE]), int(ram[PONG_BALL_X]), int(ram[PONG_BALL_Y])
        frame = int(info.get("frame", 0))
        if frame <= s["frame"]:
            s.update(y=float(y), pot=float(y), prev=float(y), ball=None, seg=None)
        s["frame"] = frame
        phase = (ale.getEpisodeFrameNumber() + 1) % 2
        # the paddle after the last step's keys; the difference from what is seen corrects it
        key = {up: -1, down: 1}.get(player.key, 0)  # the key it pressed (held or not)
        y_, pot, prev = _pong_paddle(s["y"], s["pot"], s["prev"], np.array([[key]]), 4, phase)
        error = 2.0 * (y - float(y_[0]))
        s.update(y=float(y), pot=float(np.clip(pot[0] + error, *_PG_POT)),
                 prev=float(np.clip(prev[0] + error, *_PG_POT)))  # fmt: skip
        last, s["ball"] = s["ball"], ((bx, by) if by else None)
        if not by:
            s["seg"] = None
        target, frames = float(_PG_IDLE_Y), None
        if by and last is not None:
            dx, dy = bx - last[0], by - last[1]
            # the slope since the last bounce, as the scripted demonstrator fits it (the ball's
            # y moves unevenly from step to step)
            seg = s["seg"]
            if seg is None or np.sign(dx) != seg[2] or (dy and seg[3] and np.sign(dy) != seg[3]):
                seg = s["seg"] = [bx, by, np.sign(dx), np.sign(dy)]
            seg[3] = seg[3] or np.sign(dy)
            n = abs(bx - seg[0])
            vy = (by - seg[1]) / n if n >= 4 else dy / max(abs(dx), 1)
            if 0 < dx and bx < _PG_HIT_X:
                frames = _PG_HIT_X - bx
                at_hit = reflect(by + vy * frames, *_PG_WALLS)
                target = at_hit - _PG_EDGES[int(at_hit <= _PG_MID_Y)]
            elif dx < 0:
                target = by - _PG_FOLLOW
        near = frames is not None and frames <= 4 * _PG_HUMAN_PLAN_STEPS
        steps = (frames + 3) // 4 if near else max(player.hold + player.next_hold + 1, 4)
        k = (steps, key, max(player.hold, 0), player.next_hold)
        if k not in _HOLD_PLANS:
            _HOLD_PLANS[k] = _hold_plans(*k)
        plans = _HOLD_PLANS[k]
        if near:  # where the aimed edge is when the ball arrives
            at = _pong_paddle(s["y"], s["pot"], s["prev"], plans, frames, phase)[0]
            cost = np.abs(at - target) + 0.01 * np.abs(plans).sum(1)
        else:  # where the paddle comes to rest (the pot), sooner rather than later
            rest = _pong_paddle(s["y"], s["pot"], s["prev"], plans, 4 * steps, phase)[1]
            first_change = np.where((plans == key).all(1), steps, np.argmax(plans != key, 1))
            cost = np.abs(rest - target) + 0.5 * np.abs(plans).sum(1) + 0.01 * first_change
        move = int(plans[int(np.argmin(cost)), 0])
        return down if move > 0 else up if move < 0 else noop

    return act


# Freeway RAM (AtariARI: chicken y at 14, score at 103 in BCD, car x per lane at 108..117):
# lane 0 is the bottom one; lanes 0-4 drive right and 5-9 left, one unit every 5, 4, 3, 2
# and 1 frames (lanes 4 and 5 the fastest), wrapping at 160. Lane L moves on the episode
# frames n with n % period == phase (below; the same on every seed and all game long, found
# from per-frame RAM traces), so where the cars will be is known exactly. The chicken's y is
# 6 on the kerb and grows by 1 a frame while UP is held; at 178 a point is scored and it is
# back at 6. A hit pushes it down about 24 units and stuns it. Where a car hits was found by
# writing the chicken's y and a car's x into RAM and stepping a frame: lane L's car hits
# when the chicken's y (after the frame's move) is in 13 + 16 L .. 29 + 16 L and the car's x
# in 40..53. The demonstrator plans with a unit to spare each side (39..54), and with
# 40..53 only when the margin leaves no way out (else it would take a certain hit).
FREEWAY_CHICKEN_Y, FREEWAY_CARS = 14, slice(108, 118)
_FW_PERIOD = np.array([5, 4, 3, 2, 1, 1, 2, 3, 4, 5])
_FW_PHASE = np.array([2, 2, 2, 0, 0, 0, 1, 1, 1, 1])
_FW_DIRECTION = np.array([1, 1, 1, 1, 1, -1, -1, -1, -1, -1])
_FW_BAND, _FW_HIT_X, _FW_SAFE_X = (13, 29), (40, 53), (39, 54)
_FW_SCORE_Y, _FW_BOTTOM_Y, _FW_HORIZON = 178, 6, 12


def freeway(env: Any) -> Policy:
    """Cross when the lanes ahead are clear; wait (or step back) for a gap when they are not.

    Each step plans the next 12 steps (48 frames) over UP, NOOP and DOWN by dynamic
    programming on the chicken's y, with the cars where they will be and each frame checked
    for a hit; it takes the first action of the plan that gets highest (a point is worth
    more than any height) without a hit, preferring UP, then NOOP, then DOWN. Scores 32 per
    game and is never hit on every seed tried (always UP: 20-22; random: 0).
    """
    actions = _action_ids(env, "UP", "NOOP", "DOWN")
    moves = np.array([1, 0, -1])
    ale = env.ale
    ys = np.arange(_FW_SCORE_Y + 1)
    lo = _FW_BAND[0] + 16 * np.arange(10)[:, None]
    in_band = ((ys >= lo) & (ys <= lo + _FW_BAND[1] - _FW_BAND[0])).astype(np.uint8)  # (lane, y)
    t = np.arange(4 * _FW_HORIZON + 1)[:, None]

    def plan(y0: int, cars: np.ndarray, hit_x: tuple[int, int]) -> tuple[float, int]:
        """(value, action) of the best plan from y0 when cars hit in the x range `hit_x`."""
        hot = (cars - hit_x[0]) % 160 <= hit_x[1] - hit_x[0]  # (frame, lane)
        danger = (hot.astype(np.uint8) @ in_band) > 0  # (frame, y)
        value = ys.astype(np.float64)  # after the horizon: the height reached
        for k in range(_FW_HORIZON - 1, -1, -1):
            y = np.broadcast_to(ys, (3, ys.size)).copy()
            alive = np.ones(y.shape, bool)
            scored = np.zeros(y.shape, bool)
            for f in range(1, 5):
                y = np.where(scored, y, np.clip(y + moves[:, None], _FW_BOTTOM_Y, _FW_SCORE_Y))
                scored |= alive & (y >= _FW_SCORE_Y)
                alive &= scored | ~danger[4 * k + f, y]
            # a point beats any height, sooner beats later; a hit is worst, later beats sooner
            step_value = np.where(scored, 1000.0 - k, value[y])
            step_value = np.where(alive, step_value, -10_000.0 + 100 * k)
            if k == 0:
                best = int(np.argmax(step_value[:, y0]))  # on ties the first: UP, then NOOP
                return float(step_value[best, y0]), actions[best]
            value = step_value.max(0)
        raise AssertionError("unreachable")

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        ram = ale.getRAM()
        y0 = min(int(ram[FREEWAY_CHICKEN_Y]), _FW_SCORE_Y)
        n = ale.getEpisodeFrameNumber() + t  # (frame, 1): frame t of the plan is episode frame n
        steps = (n - _FW_PHASE) // _FW_PERIOD - (n[0] - _FW_PHASE) // _FW_PERIOD
        cars = ram[FREEWAY_CARS].astype(np.int64) + _FW_DIRECTION * steps  # (frame, lane)
        value, action = plan(y0, cars, _FW_SAFE_X)
        if value < -5000:  # no way out with the margin: plan with the measured hit range
            value, action = plan(y0, cars, _FW_HIT_X)
        return action

    return act


# Boxing RAM (AtariARI: player x at 32, y at 34, the opponent's x at 33, y at 35, the clock at
# 17, scores at 18 (ours) and 19 (the computer's), both BCD), checked by stepping the game:
# RIGHT/DOWN raise 32/34 by 4 a step, LEFT/UP lower them, and on the screen our boxer's left
# edge is at column x + 5 and its top at row y + 38, the opponent's right edge at x + 16 and
# its top at y + 37 (within 2-5 pixels over 600 random steps; the arms move). Byte 57 (found
# by diffing RAM with and without FIRE) is our punching arm's reach: 0 at rest, 68-72 3-4
# steps after FIRE, back by 8 a step once FIRE is released; while FIRE is held it stays out.
# Boxers stay in x 30..101 and y 3..87. Where to stand was found by a grid search over whole
# games: 16 units of x beside the opponent and 10 above it (gap 12-20 and height 8-12 above
# all win by knockout; 6 above, or below it, land few punches and lose or draw).
BOXING_PLAYER_X, BOXING_PLAYER_Y, BOXING_ENEMY_X, BOXING_ENEMY_Y = 32, 34, 33, 35
BOXING_CLOCK, BOXING_SCORE, BOXING_ENEMY_SCORE, BOXING_ARM = 17, 18, 19, 57
_BX_X, _BX_Y = (30, 101), (3, 87)
_BX_GAP, _BX_ABOVE, _BX_REACH, _BX_BAND = 16, 10, 6, 1


def boxing(env: Any, reach: int = _BX_REACH) -> Policy:
    """Stand 16 to the side and 10 above the opponent; punch when there and the arm is back.

    Each step it moves (diagonals included) toward the spot 16 units of x on its own side of
    the opponent and 10 units above it, and presses FIRE when within 6 units of the spot
    (8 in x) with its arm at rest (a new punch needs FIRE pressed anew). Its y sits where a
    punch lands on the opponent's head. Wins by knockout (100 points) in 940-1,300 of a
    game's 1,780 steps, 75-91 points ahead, on seeds 0-11 (NOOP: -54; random: 0 to 2).
    """
    moves = {
        (dx, dy, fire): name
        for dx, h in ((-1, "LEFT"), (0, ""), (1, "RIGHT"))
        for dy, v in ((-1, "UP"), (0, ""), (1, "DOWN"))
        for fire, f in ((False, ""), (True, "FIRE"))
        if (name := v + h + f or "NOOP")
    }
    ids = dict(zip(moves.values(), _action_ids(env, *moves.values()), strict=True))
    ale = env.ale

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        ram = ale.getRAM()
        px, py = int(ram[BOXING_PLAYER_X]), int(ram[BOXING_PLAYER_Y])
        ex, ey = int(ram[BOXING_ENEMY_X]), int(ram[BOXING_ENEMY_Y])
        side = 1 if px <= ex else -1  # the opponent is to our right: stand to its left
        dx, dy = ex - side * _BX_GAP - px, ey - _BX_ABOVE - py
        fire = abs(dy) <= reach and abs(dx) <= reach + 2 and ram[BOXING_ARM] == 0
        move = (int(np.sign(dx)) * (abs(dx) > _BX_BAND), int(np.sign(dy)) * (abs(dy) > _BX_BAND))
        return ids[moves[(*move, bool(fire))]]

    return act


# A person punches on a looser cue than the demonstrator: within 10 units of the spot, not 6
# (calibrated; see recorder/human.py)
_BX_HUMAN_REACH = 10


def _boxing_for_people(env: Any, player: Any) -> Policy:
    """Boxing as a person plays it: the demonstrator, punching on the looser cue."""
    return boxing(env, reach=_BX_HUMAN_REACH)


# The games, one entry each: the demonstrator, the RAM it reads and, for the simulated people
# (recorder/human.py), what a person sees late and with noise, the noise scale (RAM units;
# Freeway: the time-to-contact fraction), how the person plays it and the human tester's score
# (Mnih et al. 2015, Extended Data Table 2).
GAMES: dict[str, GameEntry] = registry(
    GameEntry("cartpole", "CartPole-v1", cartpole),
    GameEntry("mountaincar", "MountainCar-v0", mountaincar),
    GameEntry(
        "breakout", "Breakout", breakout,
        ram={"paddle": BREAKOUT_PADDLE, "ball_x": BREAKOUT_BALL_X, "ball_y": BREAKOUT_BALL_Y,
             "score": BREAKOUT_SCORE},
        human=Human(
            Ball(BREAKOUT_BALL_X, BREAKOUT_BALL_Y, axis=0, walls=(_BK_LEFT_WALL, _BK_RIGHT_WALL)),
            noise=0.3, reference=31.8,
        ),
    ),
    GameEntry(
        "pong", "Pong", pong,
        ram={"paddle": PONG_PADDLE, "ball_x": PONG_BALL_X, "ball_y": PONG_BALL_Y},
        human=Human(
            Ball(PONG_BALL_X, PONG_BALL_Y, axis=1, walls=_PG_WALLS),
            noise=0.25, reference=9.3, play=_pong_for_people,
        ),
    ),
    GameEntry(
        "freeway", "Freeway", freeway,
        ram={"chicken_y": FREEWAY_CHICKEN_Y, "cars": FREEWAY_CARS},
        human=Human(
            Cars(FREEWAY_CARS, tuple(int(d) for d in _FW_DIRECTION),
                 column=(_FW_HIT_X[0] + _FW_HIT_X[1]) // 2),
            noise=0.01, reference=29.6,
        ),
    ),
    GameEntry(
        "boxing", "Boxing", boxing,
        ram={"player_x": BOXING_PLAYER_X, "player_y": BOXING_PLAYER_Y,
             "enemy_x": BOXING_ENEMY_X, "enemy_y": BOXING_ENEMY_Y, "arm": BOXING_ARM},
        human=Human(
            Opponent(BOXING_ENEMY_X, BOXING_ENEMY_Y, bounds=(_BX_X, _BX_Y)),
            noise=2.0, reference=4.3, play=_boxing_for_people,
        ),
    ),
)  # fmt: skip


def make_scripted(name: str, env: Any) -> Policy:
    """The scripted demonstrator `name` for `env`; ValueError names the known ones."""
    if name not in GAMES:
        raise ValueError(f"unknown scripted policy {name!r}; known: {', '.join(sorted(GAMES))}")
    return GAMES[name].demonstrator(env)
