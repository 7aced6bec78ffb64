"""System identification of a linear model ẋ = Ax + Bu (the note's Eq. 25 by default).

The engine is general: a model file (:mod:`.model`) names the states, inputs, outputs and the
regressors of each equation; :func:`identify` turns data tables into the content of
``model.json``: stepwise structure check, equation error, output error, fits, eigenvalues,
transmission zeros and responses. Modules, by responsibility:

- :mod:`.model`           model.toml loader/validator (and the shipped default)
- :mod:`.model_types`     the validated model's dataclasses (re-exported by :mod:`.model`)
- :mod:`.prepare`         records, uniform grid (or consecutive intervals), smoothed
                          derivatives, matched regressors
- :mod:`.regression`      OLS, conventional and colored-residual covariances (FFT)
- :mod:`.stepwise`        modified stepwise regression
- :mod:`.equation_error`  the regressions of a model; instrumental-variable start
- :mod:`.statespace`      affine state-space structure, exact discretisation (polynomial
                          input holds, interval means, step-length derivatives), prefix scan
- :mod:`.oe_problem`      the output-error problem on equal segments, batched
- :mod:`.oe_solver`       Schur complement, Levenberg–Marquardt step and iteration,
                          Cramér–Rao bounds
- :mod:`.oe_bounds`       output-error bounds: colored-residual correction (residual
                          autoregression with projection-corrected autocovariances)
- :mod:`.output_error`    maximum-likelihood output error (the driver)
- :mod:`.analysis`        modes, transmission zeros, responses, fit metrics
- :mod:`.blas`            one BLAS thread for the (small) products
- :mod:`.run`             :func:`identify`
"""

from samara_cli.sysid.identify import SysidParameters, identify
from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH, Model, default_model, load_model, parse_model

__all__ = ["DEFAULT_MODEL_PATH", "Model", "SysidParameters", "default_model", "identify", "load_model",
           "parse_model"]
