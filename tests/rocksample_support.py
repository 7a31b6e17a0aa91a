"""An independent answer for RockSample's fully observed values: a brute force over rock tours."""
import itertools


def best_tour(problem, x: int, y: int, mask: int) -> float:
    """max over ordered subsets of the good rocks of the discounted return from (x, y): walk there
    (Manhattan, no walls), sample each (+10), then walk east out (+10 on the step that leaves)."""
    g = problem.discount
    good = [i for i in range(problem.num_rocks) if mask >> i & 1]
    best = 10 * g ** (problem.size - 1 - x)
    for k in range(1, len(good) + 1):
        for order in itertools.permutations(good, k):
            t, value, cx, cy = 0, 0.0, x, y
            for i in order:
                rx, ry = problem.rocks[i]
                t += abs(rx - cx) + abs(ry - cy)
                value += 10 * g ** t
                t, cx, cy = t + 1, rx, ry
            best = max(best, value + 10 * g ** (t + problem.size - 1 - cx))
    return best
