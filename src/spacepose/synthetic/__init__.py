"""The embedded default dataset: a synthetic Proba-2-like spacecraft in SPADES-like sequences.

``generate_dataset(out, GeneratorOptions(...))`` (or ``spacepose generate``) renders sequences with
moderngl on a headless EGL context and writes them in the neutral format with exact labels.
"""

from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

__all__ = ["GeneratorOptions", "generate_dataset"]
