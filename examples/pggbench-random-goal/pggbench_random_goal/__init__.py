"""An example method plug-in for pggbench: DDPG+HER pursuing a uniformly random achieved goal.

The ablation of PGG's choice: the same goals to choose from (every stored achieved goal), none of
its pull toward the target. Installed (`pip install -e examples/pggbench-random-goal`), it is a
method like the built-in ones: `pggbench run --methods her,pgg,random-goal`, then report, check
and view.
"""

from pggbench.methods import GoalContext, Method, Pursued, Stateless


class RandomGoal(Stateless):
    def choose(self, context: GoalContext) -> Pursued | None:
        buffer = context.buffer
        if buffer.n_episodes == 0:
            return None  # nothing achieved yet: the target itself
        steps = buffer.T + 1
        # the cell's generator: checkpointed with the cell, so a resumed cell draws the same
        flat = context.rng.integers(0, buffer.n_episodes * steps, context.episodes)
        episode, step = flat // steps, flat % steps
        return Pursued(
            buffer.achieved_goals[episode, step].copy(),
            buffer.target_distances[episode, step].copy(),
        )


METHOD = Method(
    name="random-goal",
    label="DDPG+HER+random goal",
    her=True,
    strategy=lambda task, config: RandomGoal(),
    needs_target=True,
    summary="pursues a uniformly random stored achieved goal (example plug-in)",
)
