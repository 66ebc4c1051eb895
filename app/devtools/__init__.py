"""Tools for the tests, the benchmarks and the screenshot, not the product: a viser protocol
probe, a headless browser, and a replay served in a background thread.
"""
