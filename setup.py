import re
from pathlib import Path

from setuptools import find_packages, setup

version = {}
for line in Path("torch_acs/__init__.py").read_text().splitlines():
    if line.startswith("__version__"):
        exec(line, version)

#: Placeholder until the project has a public home; every URL below derives from it.
REPOSITORY = "https://github.com/torch-acs/torch_acs"
BRANCH = "main"


def long_description(readme: str = "README.md") -> str:
    """README with its repository-relative links made absolute (PyPI renders no
    relative paths): images point at the raw files, other links at the file
    pages."""
    text = Path(readme).read_text(encoding="utf-8")

    def absolute(match: "re.Match") -> str:
        bang, label, target = match.group(1), match.group(2), match.group(3)
        if re.match(r"[a-z][a-z0-9+.-]*:|#|/", target):  # a URL, an anchor, a site path
            return match.group(0)
        base = (f"https://raw.githubusercontent.com/{REPOSITORY.split('github.com/', 1)[1]}/"
                f"{BRANCH}/" if bang else f"{REPOSITORY}/blob/{BRANCH}/")
        return f"{bang}[{label}]({base}{target})"

    return re.sub(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)", absolute, text)


setup(
    name="torch_acs",
    version=version["__version__"],
    description="Anisotropic Chebyshev spectral CNNs (ACSCNN) for PyTorch Geometric",
    long_description=long_description(),
    long_description_content_type="text/markdown",
    author="torch_acs developers",
    license="MIT",
    license_files=["LICENSE"],
    url=REPOSITORY,
    project_urls={
        "Source": REPOSITORY,
        "Issues": f"{REPOSITORY}/issues",
        "Documentation": f"{REPOSITORY}/tree/{BRANCH}/docs",
    },
    classifiers=[
        "Development Status :: 4 - Beta",
        "Intended Audience :: Science/Research",
        "Operating System :: OS Independent",
        "Programming Language :: Python :: 3",
        "Programming Language :: Python :: 3 :: Only",
        "Programming Language :: Python :: 3.10",
        "Programming Language :: Python :: 3.11",
        "Programming Language :: Python :: 3.12",
        "Topic :: Scientific/Engineering :: Artificial Intelligence",
        "Topic :: Scientific/Engineering :: Mathematics",
    ],
    keywords=["pytorch", "pytorch-geometric", "graph neural networks", "geometric deep learning",
              "shape correspondence", "mesh", "chebyshev", "anisotropic laplacian"],
    # weights/ holds data only (no __init__.py); listed as a package of its own so
    # that setuptools ships it without its "absent from packages" deprecation path
    packages=find_packages(include=["torch_acs", "torch_acs.*"]) + ["torch_acs.pretrained.weights"],
    package_data={"torch_acs.pretrained.weights": ["*.pt"]},
    include_package_data=True,
    python_requires=">=3.10",
    # A floor only: the package installs beside any newer torch. 2.4 is the
    # oldest release with every API the code uses without a fallback
    # (torch.library.custom_op + register_fake for torch.compile,
    # torch.get_autocast_dtype(device_type)); CI runs 2.13.0. The CPU-only pin,
    # which keeps pip from pulling a multi-GB CUDA build, is installed first by
    # scripts/setup_env.sh, not declared here.
    install_requires=[
        "torch>=2.4",
        "torch-geometric>=2.5",
        "numpy>=1.23",
        "scipy>=1.9",
        "tqdm>=4.60",
        # one BLAS thread for the lambda* iteration (torch_acs.geometry.albo)
        "threadpoolctl>=3",
        # isotropic remeshing (torch_acs.transforms.RemeshTransform, the pretrained model)
        "gpytoolbox>=0.3",
    ],
    extras_require={
        "open3d": ["open3d>=0.17"],
        "sparse": ["torch-sparse"],
        "benchmark": ["potpourri3d>=1.0", "matplotlib>=3.5"],
        "docs": ["sphinx>=7"],
        "test": ["pytest>=7", "hypothesis>=6", "potpourri3d>=1.0", "matplotlib>=3.5"],
    },
)
