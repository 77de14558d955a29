rem: {attempt_share: 0.25}
