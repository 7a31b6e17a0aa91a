"""The rules of Tag (Pineau, Gordon & Thrun 2003) as used by DESPOT and its POMCP baseline, written
once as scalar functions.

Plain Python in numba's subset: `tag.py` compiles them into batched kernels for ABT, and the
pomdp-py adapter calls the same functions on Python ints, so both planners play the same game.

The floor is a set of cells on a width x height grid; cell i sits at (cell_x[i], cell_y[i]) and
cell_at[y * width + x] is its index (-1 where there is no cell). Actions: 0 north (y + 1), 1 east
(x + 1), 2 south, 3 west, 4 tag. A move into a wall leaves the robot in place; tag leaves it in
place too. Every move costs 1; tag gives +10 and ends the game when the robot and the opponent
share a cell, else -10. The opponent moves away from the robot's position before the robot's move
(as in DESPOT's transition table): along x, 0.4 to the side away from the robot (0.2 to each side
when they share a column), the same along y, and 0.2 it stays; a move into a wall is a stay.
The observation is the robot's new cell, or `num_cells` ("same cell") when it shares it with the
opponent. A tagged state has opponent -1 (terminal, absorbing).
"""
from __future__ import annotations

NORTH, EAST, SOUTH, WEST, TAG = 0, 1, 2, 3, 4
TAGGED = -1


def cell_after(cell, dx, dy, cell_x, cell_y, cell_at, width, height):
    """The cell reached from `cell` by (dx, dy), or `cell` itself if that is no cell."""
    x = cell_x[cell] + dx
    y = cell_y[cell] + dy
    if x < 0 or y < 0 or x >= width or y >= height:
        return cell
    target = cell_at[y * width + x]
    if target < 0:
        return cell
    return target


def robot_after(cell, action, cell_x, cell_y, cell_at, width, height):
    if action == NORTH:
        return cell_after(cell, 0, 1, cell_x, cell_y, cell_at, width, height)
    if action == EAST:
        return cell_after(cell, 1, 0, cell_x, cell_y, cell_at, width, height)
    if action == SOUTH:
        return cell_after(cell, 0, -1, cell_x, cell_y, cell_at, width, height)
    if action == WEST:
        return cell_after(cell, -1, 0, cell_x, cell_y, cell_at, width, height)
    return cell


def opponent_after(rob, opp, u, cell_x, cell_y, cell_at, width, height):
    """The opponent's next cell for a uniform draw u in [0, 1): the x part of the distribution
    first, then the y part, then staying (cumulative in that order)."""
    rx, ry, ox, oy = cell_x[rob], cell_y[rob], cell_x[opp], cell_y[opp]
    if ox == rx:
        if u < 0.2:
            return cell_after(opp, 1, 0, cell_x, cell_y, cell_at, width, height)
        if u < 0.4:
            return cell_after(opp, -1, 0, cell_x, cell_y, cell_at, width, height)
    elif u < 0.4:
        return cell_after(opp, 1 if ox > rx else -1, 0, cell_x, cell_y, cell_at, width, height)
    if oy == ry:
        if u < 0.6:
            return cell_after(opp, 0, 1, cell_x, cell_y, cell_at, width, height)
        if u < 0.8:
            return cell_after(opp, 0, -1, cell_x, cell_y, cell_at, width, height)
    elif u < 0.8:
        return cell_after(opp, 0, 1 if oy > ry else -1, cell_x, cell_y, cell_at, width, height)
    return opp


def step_rules(rob, opp, action, u, cell_x, cell_y, cell_at, width, height, tag_reward, move_reward):
    """One transition from a non-terminal state: (rob', opp', observation, reward, terminal)."""
    num_cells = len(cell_x)
    if action == TAG:
        if rob == opp:
            return rob, TAGGED, num_cells, tag_reward, True
        reward = -tag_reward
    else:
        reward = move_reward
    next_opp = opponent_after(rob, opp, u, cell_x, cell_y, cell_at, width, height)
    next_rob = robot_after(rob, action, cell_x, cell_y, cell_at, width, height)
    observation = num_cells if next_rob == next_opp else next_rob
    return next_rob, next_opp, observation, reward, False
