"""Prior files on disk: read and validate the arrays every prior needs.

A prior file holds ``dofs`` (names, in the order of the arrays), ``mean`` (n,) [rad]
and ``covariance`` (n, n) [rad^2]: an ``.npz`` (read by
:func:`mocap2joints.io.npz.read_npz`: no pickles, bounded size) or a Matlab ``.mat``
(v4-v7), where the mean and covariance may be named as in the paper, ``mu_o`` and
``P_o``, and ``dofs`` is a cell array of names.  :func:`read_prior_arrays` checks
them (shapes, finite, symmetric positive definite) and returns them with the file's
other arrays; :func:`mocap2joints.synergy.priors.load_prior` builds a ``Prior`` from
them, and the IK stage's prior fill (:mod:`mocap2joints.ik.posterior`) uses them
directly (this module is upstream of both).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError

__all__ = ["read_prior_arrays", "read_n_postures", "MAT_ALIASES", "SINGULAR_RCOND"]

#: A covariance whose smallest/largest eigenvalue ratio is below this is singular.
SINGULAR_RCOND = 1e-12


#: Matlab variable names accepted for the mean and covariance (ours, then the paper's).
MAT_ALIASES = {"mean": ("mean", "mu_o"), "covariance": ("covariance", "P_o")}


def _read_mat(path: Path) -> dict[str, np.ndarray]:
    """The variables of a Matlab ``.mat`` prior (v4-v7; shapes checked before loading)."""
    from scipy import io as sio

    from mocap2joints.io.npz import MAX_MEMBER_BYTES

    wanted = {"dofs", "n_postures", *MAT_ALIASES["mean"], *MAT_ALIASES["covariance"]}
    try:
        listing = sio.whosmat(str(path))
    except Exception as exc:  # noqa: BLE001 - scipy's parser raises anything (IndexError, ...)
        hint = " (Matlab v7.3 / HDF5 files: save with -v7)" if "HDF" in str(exc) else ""
        raise FileFormatError(f"cannot read prior: not a Matlab .mat file ({exc}){hint}",
                              path=path) from None
    names = []
    for name, shape, _cls in listing:
        if name not in wanted:
            continue
        if int(np.prod(shape, dtype=object)) * 8 > MAX_MEMBER_BYTES:
            raise FileFormatError(f"cannot read prior: variable {name!r} has shape {shape} "
                                  "(too large for a prior)", path=path)
        names.append(name)
    try:
        raw = sio.loadmat(str(path), variable_names=names, squeeze_me=True,
                          chars_as_strings=True)
    except Exception as exc:  # noqa: BLE001 - as above: a corrupt file is bad input
        raise FileFormatError(f"cannot read prior: corrupt .mat file ({exc})",
                              path=path) from None
    data: dict[str, np.ndarray] = {}
    for key, aliases in MAT_ALIASES.items():
        found = [a for a in aliases if a in raw]
        if len(found) > 1:
            raise FileFormatError(f"prior: both {found[0]!r} and {found[1]!r} are given; keep "
                                  "one", path=path)
        if found:
            data[key] = np.asarray(raw[found[0]])
    if "dofs" in raw:
        d = raw["dofs"]  # cellstr -> object array of str; char matrix -> str array
        d = np.atleast_1d(d)
        if d.dtype == object:
            if not all(isinstance(v, str) for v in d.ravel()):
                raise FileFormatError("prior: 'dofs' must be a cell array of DoF names",
                                      path=path)
            d = d.astype(np.str_)
        data["dofs"] = np.char.strip(d.astype(np.str_))
    if "n_postures" in raw:
        data["n_postures"] = np.asarray(raw["n_postures"])
    return data


def read_prior_arrays(path: str | Path, /) -> tuple[tuple[str, ...], np.ndarray, np.ndarray,
                                                  dict[str, np.ndarray]]:
    """Read and check a prior file's ``dofs``, ``mean`` [rad] and ``covariance`` [rad^2].

    Parameters
    ----------
    path : path-like
        ``.npz`` or ``.mat`` (module docstring).

    Returns
    -------
    dofs : tuple of str
    mean : ndarray, shape (n,)
    covariance : ndarray, shape (n, n)
        Symmetrised, positive definite.
    data : dict
        Every array the file holds (optional keys such as ``n_postures``).

    Raises
    ------
    FileFormatError
        Missing or corrupt file, missing keys (named), non-numeric arrays, shapes
        that do not match the DoFs, or a covariance that is not symmetric positive
        definite.
    """
    from mocap2joints.io.npz import float_array, read_npz, str_array

    path = Path(path)
    if path.suffix.lower() == ".mat":
        data = _read_mat(path)
    else:
        data = read_npz(path, what="prior")
    need = ["dofs", "mean", "covariance"]
    missing = [k for k in need if k not in data]
    if missing:
        alias = " (or the paper's mu_o / P_o in a .mat file)" if path.suffix.lower() == ".mat" \
            else ""
        raise FileFormatError(f"not a prior file: missing keys {', '.join(missing)}; a prior needs "
                              f"dofs (names), mean [rad] and covariance [rad^2]{alias} "
                              "(or write one with `mocap2joints prior`)", path=path)
    what = "prior"
    dofs = tuple(str(d) for d in str_array(data, "dofs", path=path, what=what))
    mean = float_array(data, "mean", path=path, what=what)
    cov = float_array(data, "covariance", path=path, what=what)
    n = len(dofs)
    if mean.shape != (n,) or cov.shape != (n, n):
        raise FileFormatError(f"mean {mean.shape} / covariance {cov.shape} do not match "
                              f"{n} DoFs ({' '.join(dofs)})", path=path)
    if len(set(dofs)) != n:
        raise FileFormatError(f"duplicate DoF names in dofs: {' '.join(dofs)}", path=path)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise FileFormatError("mean or covariance contains NaN/inf", path=path)
    return dofs, mean, _positive_definite(cov, path), data


def _positive_definite(cov: np.ndarray, path: Path) -> np.ndarray:
    """``cov`` symmetrised [rad^2]; refused unless symmetric and positive definite."""
    scale = max(float(np.abs(cov).max()), 1e-300)
    if not np.allclose(cov, cov.T, rtol=0, atol=1e-9 * scale):
        raise FileFormatError("covariance is not symmetric", path=path)
    cov = 0.5 * (cov + cov.T)
    w = np.linalg.eigvalsh(cov)[::-1]  # descending
    if w[0] <= 0 or w[-1] <= SINGULAR_RCOND * w[0]:
        raise FileFormatError(f"covariance is not positive definite (eigenvalues "
                              f"{w[-1]:.3g} .. {w[0]:.3g} rad^2); refit it with shrinkage "
                              "(`mocap2joints prior --shrinkage ledoit-wolf`)", path=path)
    return cov


def read_n_postures(data: dict[str, np.ndarray], path: str | Path) -> int | None:
    """The optional ``n_postures`` count of a prior file's arrays (``None`` when absent)."""
    from mocap2joints.io.npz import float_array

    if "n_postures" not in data:
        return None
    n_post = float_array(data, "n_postures", path=path, what="prior")
    if n_post.size != 1 or not float(n_post) >= 0 or float(n_post) != int(n_post):
        raise FileFormatError(f"n_postures must be a count, got {n_post!r}", path=path)
    return int(n_post)
