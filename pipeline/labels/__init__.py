"""Label sources: scripted teacher, CPA, similarity transfer, noisy and few-shot mixtures."""
