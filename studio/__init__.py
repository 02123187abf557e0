"""State Studio: environmental state recognition with pre-trained vision-language models and a GA over prompts."""

__version__ = "0.1.0"
