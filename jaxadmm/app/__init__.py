"""The application layer: config (schema and validation), build (config -> team problem),
solve (one config -> Solution), results (atomic result files), plots, verify (independent
checks of exported arrays), cache (compiled-program caches), batch (many formations) and cli.
"""
