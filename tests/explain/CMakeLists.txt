viper_test(localisation_test SRCS localisation_test.cc LIBS viper_explain_localisation)
viper_test(report_test SRCS report_test.cc LIBS viper_explain_report)
# protobuf before sentencepiece in NEEDED (see tests/agent/CMakeLists.txt).
viper_test(attribution_test SRCS attribution_test.cc LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_explain viper_captioner_service_training)
viper_test(explainer_test SRCS explainer_test.cc LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_explain viper_explain_report viper_captioner_service_training)
