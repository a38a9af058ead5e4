"""Makeup in UV space (paper Sec. 3.3): the alpha-blend model and a parametric makeup generator.

Convention everywhere: the refined albedo is D = A (.) B + (1 - A) (.) M, with B the bare skin, M
the makeup colour and A the alpha matte (A = 1 where there is no makeup); the visible makeup layer
is (1 - A) (.) M (EXR layers ``bare``, ``makeup``, ``alpha``, ``makeup_blend``).

Modules: :mod:`~mkdata.makeup.synthetic` (the generator), :mod:`~mkdata.makeup.prior_extractor`
(the default extractor), :mod:`~mkdata.makeup.networks` and :mod:`~mkdata.makeup.training` (the
learned extractor E). The README gives their measured errors; neither extractor meets all of
issue C's targets yet.
"""
