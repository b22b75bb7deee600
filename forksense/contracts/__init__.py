"""The contracts between services: classes, streams, messages and header helpers, codec, model card."""
