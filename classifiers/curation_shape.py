"""Shape statistics of a normalised point cloud, as vggt-omega's curation features define them.

Points are (M, 3) world coordinates centred on the cloud's centroid and divided by its mean radius, so
every distance threshold here (plane inlier band, voxel sizes, DBSCAN radius) is in units of that mean
radius. Functions that subsample take the caller's ``numpy.random.Generator`` and draw from it in the
upstream order, so one seed gives upstream's samples.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse import eye as sparse_eye
from scipy.sparse.linalg import eigsh
from scipy.spatial import ConvexHull, QhullError, cKDTree
from sklearn.cluster import DBSCAN

__all__ = [
    "coefficient_of_variation",
    "color_diversity",
    "connectivity",
    "convex_hull_ratio",
    "curvature_entropy",
    "density_uniformity",
    "dominant_planes",
    "local_geometry",
    "multiscale_roughness",
    "noise_ratio",
    "normal_consistency",
    "safe_columns",
    "safe_ratio",
    "sample_rows",
    "spectral_ratio",
    "voxel_downsample",
]


def safe_ratio(num: float, den: float, default: float = 0.0) -> float:
    """num / den, or ``default`` when |den| <= 1e-12."""
    return float(num / den) if abs(den) > 1e-12 else default


def safe_columns(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Elementwise num / den, 0 where |den| <= 1e-12."""
    out = np.zeros_like(num, dtype=np.float64)
    np.divide(num, den, out=out, where=np.abs(den) > 1e-12)
    return out


def coefficient_of_variation(values: np.ndarray) -> float:
    """std / mean (population std), 0 for a zero mean."""
    return safe_ratio(float(np.std(values)), float(np.mean(values)))


def sample_rows(array: np.ndarray, limit: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``limit`` rows of ``array`` in their original order; draws from ``rng`` only when it must."""
    if len(array) <= limit:
        return array
    return array[np.sort(rng.choice(len(array), limit, replace=False))]


def voxel_downsample(points: np.ndarray, size: float) -> np.ndarray:
    """The first point (in input order) of every occupied voxel of edge ``size``, in input order."""
    cells = np.floor(points / size).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]


def _covariances(neighbourhoods: np.ndarray) -> np.ndarray:
    """(M, 3, 3) sample covariances of (M, k, 3) neighbourhoods (divisor k - 1)."""
    centred = neighbourhoods - neighbourhoods.mean(axis=1, keepdims=True)
    k = neighbourhoods.shape[1]
    return np.einsum("mki,mkj->mij", centred, centred) / max(k - 1, 1)


def local_geometry(
    points: np.ndarray, rng: np.random.Generator, limit: int = 2000, k: int = 30
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-analysis of the k-NN neighbourhood of up to ``limit`` sampled points.

    Returns (eigenvalues (M, 3) ascending and clipped at 0, normals (M, 3) = eigenvector of the smallest
    eigenvalue, the sampled points (M, 3)). Raises ValueError for fewer than 3 points.
    """
    sample = sample_rows(points, limit, rng)
    k = min(k, len(sample))
    if k < 3:
        raise ValueError("point cloud too small for local geometry")
    _, idx = cKDTree(sample).query(sample, k=k)
    values, vectors = np.linalg.eigh(_covariances(sample[idx]))
    return np.maximum(values, 0.0), vectors[:, :, 0], sample


def dominant_planes(
    points: np.ndarray, rng: np.random.Generator, rounds: int = 3, trials: int = 1000, band: float = 0.02
) -> tuple[float, float]:
    """(largest, summed) share of up to 5000 sampled points on the best RANSAC planes of ``rounds``
    sequential rounds, each removing its inliers; ``band`` is the inlier distance (mean radii)."""
    remaining = sample_rows(points, 5000, rng)
    total = len(remaining)
    shares: list[float] = []
    for _ in range(rounds):
        if len(remaining) < 3:
            break
        triples = np.stack([remaining[rng.choice(len(remaining), 3, replace=False)] for _ in range(trials)])
        normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
        norms = np.linalg.norm(normals, axis=1)
        usable = norms > 1e-12
        normals[usable] /= norms[usable, None]
        counts = np.full(trials, -1, dtype=np.int64)
        for start in range(0, trials, 64):  # 64 candidate planes at a time bounds memory at 64 x 5000 x 3
            sl = slice(start, start + 64)
            dist = np.abs(np.einsum("tmi,ti->tm", remaining[None] - triples[sl, 0, None], normals[sl]))
            counts[sl] = np.where(usable[sl], (dist <= band).sum(axis=1), -1)
        best = int(np.argmax(counts))  # the first best trial, as a sequential "strictly better" search keeps
        if counts[best] <= 0:
            break
        inliers = np.abs(np.einsum("mi,i->m", remaining - triples[best, 0], normals[best])) <= band
        shares.append(int(inliers.sum()) / total)
        remaining = remaining[~inliers]
    return max(shares, default=0.0), float(np.sum(shares))


def multiscale_roughness(points: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """(roughness at voxel 0.01 / roughness at voxel 0.2, 1 - CV of the four roughness values) where a
    scale's roughness is the mean over up to 1250 voxel-downsampled points of sqrt of the smallest
    eigenvalue of their 30-NN covariance; voxel sizes 0.01, 0.05, 0.1, 0.2 mean radii."""
    values = []
    for size in (0.01, 0.05, 0.1, 0.2):
        sub = sample_rows(voxel_downsample(points, size), 1250, rng)
        if len(sub) < 3:
            values.append(0.0)
            continue
        _, idx = cKDTree(sub).query(sub, k=min(30, len(sub)))
        smallest = np.linalg.eigvalsh(_covariances(sub[idx]))[:, 0]
        values.append(float(np.mean(np.sqrt(np.maximum(smallest, 0.0)))))
    arr = np.asarray(values)
    ratio = safe_ratio(values[0], values[-1], default=1.0)
    consistency = max(0.0, 1.0 - coefficient_of_variation(arr)) if float(np.mean(arr)) > 1e-9 else 0.0
    return ratio, consistency


def convex_hull_ratio(points: np.ndarray) -> float:
    """Convex-hull volume / axis-aligned bounding-box volume; 0 for a degenerate hull."""
    try:
        hull = ConvexHull(points).volume
    except QhullError:
        return 0.0
    return safe_ratio(hull, float(np.prod(np.ptp(points, axis=0))))


def curvature_entropy(eigenvalues: np.ndarray) -> float:
    """Entropy (bits) of a 50-bin histogram of the surface variation l_min / (l1 + l2 + l3)."""
    variation = safe_columns(eigenvalues[:, 0], eigenvalues.sum(axis=1))
    counts, _ = np.histogram(variation, bins=50)
    p = counts[counts > 0] / counts.sum()
    return float(-np.sum(p * np.log2(p)))


def normal_consistency(points: np.ndarray, normals: np.ndarray) -> float:
    """Median over points of the mean |cos| between its normal and those of its 20 nearest points."""
    _, idx = cKDTree(points).query(points, k=min(20, len(points)))
    scores = np.abs(np.einsum("mki,mi->mk", normals[idx], normals)).mean(axis=1)
    return float(np.median(scores))


def connectivity(points: np.ndarray) -> float:
    """Share of the largest DBSCAN cluster (eps 0.1, 10 samples) among clustered points of the first
    10000 voxel-downsampled (0.05) points; 0 when nothing clusters."""
    sub = voxel_downsample(points, 0.05)[:10_000]
    labels = DBSCAN(eps=0.1, min_samples=10).fit_predict(sub)
    _, counts = np.unique(labels[labels >= 0], return_counts=True)
    return float(counts.max() / counts.sum()) if len(counts) else 0.0


def density_uniformity(points: np.ndarray, rng: np.random.Generator) -> float:
    """CV of the distance from up to 5000 sampled points to their 10th nearest point of the cloud."""
    samples = sample_rows(points, 5000, rng)
    dist, _ = cKDTree(points).query(samples, k=min(11, len(points)))
    return coefficient_of_variation(dist[:, -1])


def noise_ratio(points: np.ndarray, rng: np.random.Generator) -> float:
    """Share of up to 10000 sampled points whose mean 20-NN distance exceeds the mean by 2 std."""
    samples = sample_rows(points, 10_000, rng)
    dist, _ = cKDTree(samples).query(samples, k=min(21, len(samples)))
    means = dist[:, 1:].mean(axis=1)
    return float(np.mean(means > means.mean() + 2.0 * means.std()))


def color_diversity(colors: np.ndarray, rng: np.random.Generator) -> float:
    """Mean over the L, a, b channels of the std of up to 5000 sampled (M, 3) uint8 RGB colours in CIELAB."""
    sample = sample_rows(colors, 5000, rng).astype(np.float32) / 255.0
    lab = cv2.cvtColor(sample.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3)
    return float(np.mean(np.std(lab, axis=0)))


def spectral_ratio(points: np.ndarray, rng: np.random.Generator) -> float:
    """Upper-half / lower-half sum of the smallest 25 non-zero eigenvalues of the normalised graph
    Laplacian of a 15-NN Gaussian graph on up to 1000 sampled points; capped at 100."""
    pts = sample_rows(points, 1000, rng)
    k = min(16, len(pts))
    dist, idx = cKDTree(pts).query(pts, k=k)
    rows = np.repeat(np.arange(len(pts)), k - 1)
    sigma2 = np.repeat(np.maximum(2.0 * np.median(dist[:, 1:], axis=1) ** 2, 1e-12), k - 1)
    weights = np.exp(-(dist[:, 1:].reshape(-1) ** 2) / sigma2)
    adjacency = csr_matrix((weights, (rows, idx[:, 1:].reshape(-1))), shape=(len(pts), len(pts)))
    adjacency = (adjacency + adjacency.T) * 0.5
    inv_sqrt = 1.0 / np.sqrt(np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1e-12))
    laplacian = sparse_eye(len(pts), format="csr") - adjacency.multiply(inv_sqrt[:, None]).multiply(inv_sqrt[None, :])
    count = min(25, len(pts) - 1)
    if count < 10:
        return 100.0
    eig = np.sort(eigsh(laplacian, k=count, which="SM", v0=np.ones(len(pts)), return_eigenvectors=False))
    eig = eig[eig > 1e-10]
    if len(eig) < 10:
        return 100.0
    mid = len(eig) // 2
    return min(100.0, safe_ratio(float(np.sum(eig[mid:])), float(np.sum(eig[:mid])), 100.0))
