"""Hindsight limits of an episode: what the agents could have done, knowing the obstacles' moves.

`recording` plays and records an episode, `space_time` holds the world's move rules as
reachability over time, `bound` gives each agent's chance alone (the single-agent hindsight
bound), `prioritized` plans all agents one after the other (the prioritized reference),
`plan_check` checks a joint plan against the rules, and `runs` is `abmapper bound`. Numpy only.
"""
