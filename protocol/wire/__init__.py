"""The wire format: the key expressions (`keys`), the messages as msgspec Structs and the codec
that validates while it decodes (`messages`), and which steps and rounds a receiver admits
(`admission`). Nothing here opens a session or reads a scenario."""
