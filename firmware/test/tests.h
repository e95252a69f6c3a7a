/* Every unit test of the reference device (run by test_main.c, in this order). */
#ifndef FL_TESTS_H
#define FL_TESTS_H

#define FL_TEST_LIST(X) \
    X(test_sha256_fips_examples) \
    X(test_sha256_split_updates) \
    X(test_hmac_rfc4231) \
    X(test_hmac_two_part_and_compare) \
    X(test_vector_hello_challenge) \
    X(test_vector_session_keys) \
    X(test_vector_commands_sample) \
    X(test_vector_bit_flips) \
    X(test_window_vectors) \
    X(test_wire_fields) \
    X(test_safety_config_refused) \
    X(test_safety_start_disabled) \
    X(test_safety_timeout_elapsed_time) \
    X(test_safety_timeout_defect) \
    X(test_safety_clamp) \
    X(test_safety_non_finite_command) \
    X(test_safety_position_limit) \
    X(test_safety_faults) \
    X(test_device_boot) \
    X(test_device_session) \
    X(test_device_refusals) \
    X(test_device_new_session_and_restart) \
    X(test_device_hello_exhausted) \
    X(test_device_limits_in_samples) \
    X(test_device_defects)

#define FL_DECLARE(name) void name(void);
FL_TEST_LIST(FL_DECLARE)
#undef FL_DECLARE

#endif
