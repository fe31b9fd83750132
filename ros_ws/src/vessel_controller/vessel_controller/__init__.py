"""Controller node: cooperative adaptive tracking law (20)-(26) of one follower from quantized states."""
