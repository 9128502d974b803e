# The CLI as a user runs it: bad flag values are refused before anything loads.
add_test(NAME flag_errors_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/flag_errors_test.sh $<TARGET_FILE:viper>)
set_tests_properties(flag_errors_test PROPERTIES TIMEOUT 300)
