"""One vehicle's share of the service, and the network between such agents.

``offboard agent MISSION --vehicle NAME`` runs the tick for one vehicle on its own
companion computer. The agents exchange their states, predictions and committed plans
(:mod:`~offboard.agents.messages`, a versioned binary schema) over a pub/sub network
(:mod:`~offboard.agents.bus`): Zenoh between processes
(:mod:`~offboard.agents.zenoh_bus`), an in-memory network in lockstep, each with the same
seeded model of delay, jitter and loss. :mod:`~offboard.agents.network` is one agent's
view of it: the newest message of each kind from each neighbour, with its age.
"""
