"""Statistical makeup models (PCA, out of core) and reconstruction with them.

Fitting one on a built dataset is :func:`mkdata.dataset.model_fit.fit_dataset` (also
``mkdata.dataset.fit_dataset``): the models know nothing of datasets.
"""

from mkdata.model.makeup_model import KINDS, MakeupModel
from mkdata.model.pca import TexturePCA

__all__ = ["KINDS", "MakeupModel", "TexturePCA"]
