"""Numeric kernels generated from the built-ins' sympy definitions. Do not edit by hand."""
