"""Statistical makeup models (PCA, out of core) and reconstruction with them.

Fitting one on a built dataset is :func:`mkdata.dataset.model_fit.fit_dataset` (also
``mkdata.dataset.fit_dataset``): the models know nothing of datasets.
"""

from mkdata.model.makeup_model import KINDS, MakeupModel
from mkdata.model.pca import TexturePCA

__all__ = ["KINDS", "MakeupModel", "TexturePCA"]


def __getattr__(name: str):
    # ``from mkdata.model import fit_dataset``, as the docs of earlier versions showed: kept
    # working (with a warning) while it moved to the dataset package; tests/test_layers.py lists
    # this as the one compatibility arrow upwards
    if name == "fit_dataset":
        import warnings

        from mkdata.dataset.model_fit import fit_dataset

        warnings.warn(
            "mkdata.model.fit_dataset moved to mkdata.dataset.fit_dataset", DeprecationWarning, 2
        )
        return fit_dataset
    raise AttributeError(f"module 'mkdata.model' has no attribute {name!r}")
