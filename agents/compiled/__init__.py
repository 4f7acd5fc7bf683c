"""Compiled functions and their caches: CasADi code generation (``codegen``), in-place calls
(``inplace``), the optimized BLASFEO (``blasfeo``).
"""
