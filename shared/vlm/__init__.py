"""The VLM side both brains share: config, OpenAI-compatible client, prompts, reply parsing, brains."""
