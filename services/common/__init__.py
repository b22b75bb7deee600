"""Code shared by every forksense service: contracts (classes, streams, messages), runtime, codecs.

Services never import each other; what two of them need lives here.
"""
