"""Every object of ``mixed`` as a PettingZoo agent, acting at random; an object joins and one
leaves half-way. Run: ``python examples/pettingzoo_loop.py``."""

import paprl.pettingzoo

env = paprl.pettingzoo.env(scene="mixed", seed=0, max_episodes=1000)
env.reset(seed=0)
total = {}
for step, agent in enumerate(env.agent_iter(max_iter=5000)):
    obs, reward, terminated, truncated, info = env.last()
    total[agent] = total.get(agent, 0.0) + reward
    env.step(None if terminated or truncated else env.action_space(agent).sample())
    if step == 300:  # the last slot's object leaves at the end of this episode ...
        leaving = env.agents[-1]
        newcomer = (env.infos[leaving]["class_name"], env.infos[leaving]["position"])
        env.remove_object(leaving)
    if step == 900:  # ... and a newcomer of its class takes the slot (under a new name)
        print("joined:", env.add_object(*newcomer))
env.close()
for agent, r in total.items():
    print(f"{agent:>8}: total reward {r:.2f}")
