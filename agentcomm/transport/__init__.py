"""Zenoh plumbing, and the only package that imports :mod:`zenoh`: sessions and their
configs, key expressions, the callback-to-asyncio bridge, the role runtime, security configs.
"""
