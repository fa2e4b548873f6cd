"""``titan-daemon scenario``: closed-loop runs in simulated time through the whole CAN path
(the rig, metrics, the flat and paper scenarios, recording a scenario to MCAP)."""
