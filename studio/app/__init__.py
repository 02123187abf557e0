"""The studio web app (viser): a view over the project, prompt, model and tuning modules."""
