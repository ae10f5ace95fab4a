"""A user agent file for the resume tests: the cruise agent, which also appends each route it is
reset for to the file that ETA_TEST_RESETS names ("<route id> <pid>" a line). With ETA_TEST_HOLD=N
each of its processes stops for good at its (N+1)-th reset, so that a run can be killed with
exactly the records of the routes before that on disk."""
import os
import time

from eta_bench.agents.cruise import CruiseAgent


class CountingCruise(CruiseAgent):
    name = "counting-cruise"

    def __init__(self):
        super().__init__()
        self.resets = 0

    def reset(self, route):
        super().reset(route)
        with open(os.environ["ETA_TEST_RESETS"], "a") as f:
            f.write(f"{route.route_id} {os.getpid()}\n")
        self.resets += 1
        hold = os.environ.get("ETA_TEST_HOLD")
        if hold and self.resets > int(hold):
            time.sleep(3600)  # killed long before this ends
