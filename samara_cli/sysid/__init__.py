"""System identification of a linear model ẋ = Ax + Bu (the note's Eq. 25 by default).

The engine is general: a model file (:mod:`.model_file`) names the states, inputs, outputs and the
regressors of each equation; :func:`identify` turns data tables into the content of
``model.json`` (the typed :class:`~.result.IdentificationResult`): stepwise structure check,
equation error, output error, fits, eigenvalues, transmission zeros and responses. Modules, by
responsibility:

- :mod:`.options`         SysidParameters (the stage's options), OEOptions
- :mod:`.result`          the typed result (IdentificationResult), model.json, the JSON Schema
                          (schema/model-1.json)
- :mod:`.estimates`       the result's per-method part: estimates, fits, modes, zeros, solver
- :mod:`.jsonform`        dataclasses <-> plain JSON data and its JSON Schema (generic codec)
- :mod:`.model_file`      model.toml loader/validator (and the shipped default)
- :mod:`.model_types`     the validated model's dataclasses
- :mod:`.prepare`         records, uniform grid (or consecutive intervals)
- :mod:`.prepare_runs`    the tables' usable rows as runs (gaps, record/reference splits)
- :mod:`.prepare_cells`   averaged data as consecutive intervals: gaps bridged, inputs over them
- :mod:`.prepare_constants` the model's constants and term expressions per record
- :mod:`.derivative`      smoothed derivatives, matched regressors
- :mod:`.regression`      OLS, conventional and colored-residual covariances (FFT)
- :mod:`.stepwise`        modified stepwise regression
- :mod:`.equation_error`  the regressions of a model; instrumental-variable start
- :mod:`.statespace`      affine state-space structure, exact discretisation (polynomial
                          input holds, interval means, step-length derivatives), prefix scan
- :mod:`.oe_linalg`       residual covariance, Schur complement, Levenberg–Marquardt step
- :mod:`.oe_problem`      the output-error problem on equal segments, batched
- :mod:`.oe_solver`       Levenberg–Marquardt iteration (LMFit, LMRun), Cramér–Rao bounds
- :mod:`.oe_bounds`       output-error bounds: colored-residual correction (residual
                          autoregression with projection-corrected autocovariances)
- :mod:`.output_error`    maximum-likelihood output error (the driver)
- :mod:`.analysis`        modes, transmission zeros, responses, fit metrics
- :mod:`.assemble`        the typed result's pieces from the estimators' outputs
- :mod:`.identify`        :func:`identify` (structure, equation error, output error, analysis steps)
- :mod:`.fourier`         finite Fourier transform at chosen frequencies (non-uniform samples)
- :mod:`.fd_data`         frequency-domain records: band, DFT bins, transforms (FDOptions)
- :mod:`.fd_equation_error` frequency-domain equation error (SIDPAC fdee)
- :mod:`.fd_output_error` frequency-domain output error on the sampled system's transfer function (fdoe)
- :mod:`.fd_step`         the frequency-domain block of the result (``--method frequency``)
- :mod:`.replay`          the model time histories behind a result
- :mod:`.blas`            one BLAS thread for the (small) products
- :mod:`.validate`        a model held fixed predicts other flights (biases re-estimated)
- :mod:`.validate_stats`  prediction metrics (fit %, Theil U), bias fit, jackknife s.e.
- :mod:`.validate_cv`     leave-one-out over a campaign: jackknife vs pooled corrected s.e.
- :mod:`.validate_result` the typed validation.json
"""

from samara_cli.sysid.identify import identify
from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH, Model, default_model, load_model, parse_model
from samara_cli.sysid.options import OEOptions, SysidParameters
from samara_cli.sysid.result import IdentificationResult

__all__ = ["DEFAULT_MODEL_PATH", "IdentificationResult", "Model", "OEOptions", "SysidParameters", "default_model",
           "identify", "load_model", "parse_model"]
