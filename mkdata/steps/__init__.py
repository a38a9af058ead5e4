"""The pipeline's steps, in order; each module takes one portrait one step further.

1. :mod:`mkdata.steps.unwrap`: load, detect the face, build the image mask, unwrap to UV (T_u).
"""
