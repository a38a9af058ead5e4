"""FLAME 2020 (Li et al. 2017) for users who hold its licence: loading the model files without
chumpy and without running pickled code, linear blend skinning, the shape / expression / albedo
models, landmark fitting, and FLAME's UV layout. Nothing of FLAME ships with mkdata."""
