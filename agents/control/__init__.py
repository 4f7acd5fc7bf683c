"""The controllers, transport-free.

- ``ocp``: OCP_1 and OCP_i, their stage functions and their transcription for the baseline;
- ``controller``: the step record, the ``Controller`` interface, the IPOPT baseline;
- ``outcome``: ``StepOutcome`` and the time series' ``status`` text;
- ``factory``: the controller a mission names; ``injection``: injected solver failures;
- the RTI path (``rti``): the stage formulation (``stage``), the decision-variable layout
  (``stage_layout``), the stage-wise OCP shared with acados (``stage_ocp``), the converged first
  solve (``first_solve``, kept by ``solution_cache``), the QP and its back ends (``qp``,
  ``qp_hpipm`` with ``qp_workspaces`` over ``hpipm``, ``qp_conic``), the convexification and
  plausibility numerics (``numerics``);
- ``acados_rti``: the same stage-wise OCP by acados;
- ``safety_filter`` and ``estimator``: the CBF safety filter and the current estimator.
"""
