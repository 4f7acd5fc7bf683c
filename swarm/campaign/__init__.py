"""Campaigns: many missions drawn from a spec (``generate``, ``spec``), flown in parallel and judged
against declared criteria, into one table and a report (``criteria``, ``runner``, ``table``,
``report``). Above the simulation and the runtime (a mission is flown as ``swarm simulate`` flies
it), below the CLI."""
