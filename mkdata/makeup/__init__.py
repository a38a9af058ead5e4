"""Makeup in UV space (paper Sec. 3.3): the alpha-blend model and a parametric makeup generator.

Convention everywhere: the refined albedo is D = A (.) B + (1 - A) (.) M, with B the bare skin, M
the makeup colour and A the alpha matte (A = 1 where there is no makeup); the visible makeup layer
is (1 - A) (.) M (EXR layers ``bare``, ``makeup``, ``alpha``, ``makeup_blend``).

Status: the generator (:mod:`mkdata.makeup.synthetic`) is complete; the prior-based extractor
(:mod:`mkdata.makeup.prior_extractor`, behind ``mkdata extract`` and ``mkdata run``) is a first
version (see the README for its measured errors); the learned extractor E is not written yet.
"""
