import numpy as np

from con_bench.envs.maze import ConMazeEnv, ConMazeVectorEnv


def _stream(seed, steps, action_seed=0, **kwargs):
    env = ConMazeEnv(**kwargs)
    actions = np.random.default_rng(action_seed).integers(env.action_space.n, size=steps)
    obs, info = env.reset(seed=seed)
    frames, goals, infos = [obs["image"]], [obs["goal"]], [info]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(int(a))
        frames.append(obs["image"])
        goals.append(obs["goal"])
        infos.append(info)
    return np.stack(frames), np.array(goals), infos


def test_same_seed_same_stream_over_2000_steps():
    frames_a, goals_a, infos_a = _stream(11, 2000, task_max_steps=100)
    frames_b, goals_b, infos_b = _stream(11, 2000, task_max_steps=100)
    np.testing.assert_array_equal(frames_a, frames_b)
    np.testing.assert_array_equal(goals_a, goals_b)
    assert infos_a == infos_b
    assert infos_a[-1]["task_index"] >= 5  # several goals were issued


def test_different_seeds_give_different_mazes():
    layouts = []
    for seed in range(20):
        env = ConMazeEnv()
        env.reset(seed=seed)
        layouts.append(env.core.layouts[0])
    walls = {layout.walls.tobytes() for layout in layouts}
    assert len(walls) == 20
    patterns = {(layout.wall_pattern, layout.wall_texture.tobytes()) for layout in layouts}
    assert len(patterns) == 20


def test_reset_without_seed_moves_to_a_new_maze():
    env = ConMazeEnv()
    env.reset(seed=5)
    first = env.core.layouts[0].walls.copy()
    env.reset()
    assert not np.array_equal(first, env.core.layouts[0].walls)
    env.reset(seed=5)
    np.testing.assert_array_equal(first, env.core.layouts[0].walls)


def test_privileged_flag_does_not_change_the_stream():
    frames_a, goals_a, _ = _stream(4, 600, task_max_steps=50)
    frames_b, goals_b, _ = _stream(4, 600, task_max_steps=50, privileged=True)
    np.testing.assert_array_equal(frames_a, frames_b)
    np.testing.assert_array_equal(goals_a, goals_b)


def test_vector_sub_env_equals_single_env_with_the_same_seed():
    n, steps, max_steps = 4, 400, 150  # crosses two autoresets
    envs = ConMazeVectorEnv(n, max_steps=max_steps, task_max_steps=40)
    actions = np.random.default_rng(0).integers(3, size=(steps, n))
    obs, info = envs.reset(seed=100)
    vec_frames, vec_goals, vec_trunc = [obs["image"]], [obs["goal"]], []
    for a in actions:
        obs, reward, terminated, truncated, info = envs.step(a)
        vec_frames.append(obs["image"])
        vec_goals.append(obs["goal"])
        vec_trunc.append(truncated)
    vec_frames, vec_goals, vec_trunc = np.stack(vec_frames), np.stack(vec_goals), np.stack(vec_trunc)

    for i in range(n):
        env = ConMazeEnv(max_steps=max_steps, task_max_steps=40)
        env.reset(seed=100 + i)
        np.testing.assert_array_equal(env.core.images(np.zeros(1, dtype=int))[0], vec_frames[0, i])
        needs_reset = False
        for t, a in enumerate(actions[:, i]):
            if needs_reset:  # next-step autoreset: the vector env ignored this action
                obs, info = env.reset()
                needs_reset = False
            else:
                obs, reward, terminated, truncated, info = env.step(int(a))
                assert truncated == vec_trunc[t, i]
                needs_reset = truncated
            np.testing.assert_array_equal(obs["image"], vec_frames[t + 1, i])
            assert obs["goal"] == vec_goals[t + 1, i]
